"""The daemon as a service: the process around the loop (daemon), its control socket (server, protocol) and systemd notification (sdnotify)."""
