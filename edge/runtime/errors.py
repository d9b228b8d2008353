"""Start-up failures of ``edge run``: one line each and a distinct exit code, so systemd's restart
policy and the operator can tell them apart (the unit does not restart on 2, 4 and 7: restarting
cannot fix a bad config, missing model weights, a broken goals file or a damaged recording).

| code | meaning                                                       | restarted |
|------|---------------------------------------------------------------|-----------|
| 0    | clean exit (SIGTERM, end of a recording or of the sim episodes)|           |
| 1    | unexpected internal error (a traceback is logged)              | yes       |
| 2    | bad configuration (the key, the value and what is allowed)     | no        |
| 3    | no camera: the source did not open or sent no frame in time   | yes       |
| 4    | perception models failed to load or validate                   | no        |
| 5    | no pose within the start-up timeout                            | yes       |
| 6    | the checkpoint directory cannot be created or written          | yes       |
| 7    | the goals file cannot be read or is not a list of goals        | no        |
| 8    | the middleware (ROS 2) is missing or the node failed to start  | yes       |
| 9    | a recording had more damaged frames than playback.max_bad_frames | no      |
"""

from __future__ import annotations

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_CONFIG = 2
EXIT_NO_CAMERA = 3
EXIT_MODELS = 4
EXIT_NO_POSE = 5
EXIT_CHECKPOINT = 6
EXIT_GOALS = 7
EXIT_MIDDLEWARE = 8
EXIT_BAD_RECORDING = 9

NO_RESTART = (EXIT_CONFIG, EXIT_MODELS, EXIT_GOALS, EXIT_BAD_RECORDING)


class StartupError(RuntimeError):
    """A condition the runtime cannot start under; ``str()`` is the one line for the operator."""

    exit_code = EXIT_INTERNAL


class SourceError(StartupError):
    """No camera: the frame source failed to open, or no frame arrived in time."""

    exit_code = EXIT_NO_CAMERA


class ModelLoadError(StartupError):
    """Perception could not be built (missing or invalid model files)."""

    exit_code = EXIT_MODELS


class PoseError(StartupError):
    """No pose arrived within the start-up timeout."""

    exit_code = EXIT_NO_POSE


class CheckpointStorageError(StartupError):
    """The checkpoint directory is unusable."""

    exit_code = EXIT_CHECKPOINT


class GoalFileError(StartupError):
    """The goals file is unreadable or not a list of goals (single malformed goals are only logged)."""

    exit_code = EXIT_GOALS


class MiddlewareError(StartupError):
    """ROS 2 is missing or the node could not start."""

    exit_code = EXIT_MIDDLEWARE


class RecordingDamaged(StartupError):
    """A played recording had more damaged (skipped) frames than ``playback.max_bad_frames``; the
    run went on to the end, and its exit code says the input was not whole."""

    exit_code = EXIT_BAD_RECORDING
