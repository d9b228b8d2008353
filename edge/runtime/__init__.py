"""The robot process: an asyncio pipeline from a frame source to an action sink around the agent
step, with safety holds, a goal stream, checkpoints and a systemd watchdog. See ``interfaces.py``
for the seams that sources, sinks, the ROS node and the recorder implement."""
