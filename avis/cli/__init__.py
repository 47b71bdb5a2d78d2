"""The ``avis`` command line: one module per subcommand (``add_arguments`` and ``run``), dispatched by :mod:`avis.cli.main`."""
