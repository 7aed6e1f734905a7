"""The reproduction report: the claims registry, the document and its rendering.

* :mod:`tiltcas.report.claims`: one small function per claim, a stage is a list of them;
* :mod:`tiltcas.report.document`: ``report.md``, ``report.html``, ``claims.json`` and the
  docs page of a run (``python -m tiltcas.report DIR``);
* :mod:`tiltcas.report.render`: Markdown to HTML with offline mathematics.

The names a stage or a script needs are importable from here.
"""

from tiltcas.report.claims import VERDICTS, Claim, Configuration, StageResult
from tiltcas.report.document import docs_page, main, write_report

__all__ = ["Claim", "Configuration", "StageResult", "VERDICTS", "docs_page", "main", "write_report"]
