"""``python -m evaluation`` is the ``teleop-intent`` command."""

from evaluation.cli import main

raise SystemExit(main())
