"""Running ``edge run`` as a systemd service: the unit file shipped with the package, its installer,
and a small sd_notify client (READY, WATCHDOG, STATUS, STOPPING on ``$NOTIFY_SOCKET``)."""
