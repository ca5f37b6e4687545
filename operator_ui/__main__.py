"""``python -m operator_ui``: serve the operator station (see ``operator_ui.app``)."""

from operator_ui.app import main

raise SystemExit(main())
