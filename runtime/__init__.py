"""The controller runtime: the fixed-rate loop (read -> supervise -> control -> limit -> write ->
record), its clocks, the safety supervisor, force limits, excitation injection, the recorder,
the daemon with its Unix-socket control protocol, and the ``avis`` command line (cli.py and
the cmd_*.py modules). Nothing outside the command line imports this package."""
