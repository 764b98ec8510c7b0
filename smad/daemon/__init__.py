"""The daemon's outside: Unix-socket API (server, client, CLI), sd_notify, and the DaemonCore contract."""
