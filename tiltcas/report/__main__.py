"""``python -m tiltcas.report DIR`` prints the docs page of a reproduce directory."""

from tiltcas.report.document import main

raise SystemExit(main())
