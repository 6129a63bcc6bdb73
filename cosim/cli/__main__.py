"""``python -m cosim.cli`` is the ``cosim`` command (signal handling included: :func:`cosim.cli.main`)."""

from cosim.cli import main

raise SystemExit(main())
