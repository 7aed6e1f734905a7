"""The documentation builds with every warning an error (broken links included), offline.

Sphinx with MyST pages, numpydoc and pydata-sphinx-theme (the reasons are in
docs/contributing.md); formulas become MathML at build time, so the pages need no
network and no JavaScript to show them.
"""

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"

pytestmark = pytest.mark.skipif(
    shutil.which("sphinx-build") is None and not (Path(sys.executable).parent / "sphinx-build").exists(),
    reason="sphinx not installed (pip install '.[test]')",
)


def _build(src: Path, out: Path) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).parent / "sphinx-build"
    cmd = [str(exe) if exe.exists() else "sphinx-build", "-E", "-W", "--keep-going", "-q", "-b", "html"]
    return subprocess.run([*cmd, str(src), str(out)], capture_output=True, text=True, timeout=900)


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("site")
    p = _build(DOCS, out)
    assert p.returncode == 0, (p.stdout + p.stderr)[-4000:]
    return out


def test_docs_build_strict(site):
    cli = (site / "cli.html").read_text()
    assert "tiltcas simulate" in cli and "--gait" in cli  # generated from build_parser()
    api = (site / "api.html").read_text()
    assert 'id="tiltcas.flight.simulator.Simulator"' in api  # numpydoc/autodoc reference


def test_math_is_mathml_and_pages_are_offline(site):
    theory = (site / "theory.html").read_text()
    assert theory.count("<math") >= 20
    assert "$" not in re.sub(r"<pre.*?</pre>|<code.*?</code>", "", theory, flags=re.S)  # no raw TeX left
    for page in site.glob("*.html"):
        html = page.read_text()
        remote = re.findall(r'<(?:script|link)[^>]+(?:src|href)="(?:https?:)?//[^"]+"', html)
        assert remote == [], (page.name, remote[:3])  # no CDN: scripts, styles, fonts are local
        assert not re.search(r"<script[^>]*(mathjax|katex)", html, re.I), page.name  # no math JS


def test_broken_link_fails_the_build(tmp_path):
    src = tmp_path / "docs"
    shutil.copytree(DOCS / "_ext", src / "_ext")
    shutil.copy(DOCS / "conf.py", src / "conf.py")
    (src / "index.md").write_text(
        "# t\n\nThe matrix $[F; \\tau](\\alpha)$ is fine, [F; tau](alpha) is a link.\n"
    )
    p = _build(src, tmp_path / "site")
    assert p.returncode != 0
    assert "cross-reference target not found: 'alpha'" in p.stderr


def _public_modules() -> set[str]:
    """Every module of the installed package whose dotted path has no private part."""
    import tiltcas

    pkg = Path(tiltcas.__file__).resolve().parent
    out = set()
    for path in pkg.rglob("*.py"):
        parts = list(path.relative_to(pkg.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        if not any(p.startswith("_") for p in parts[1:]):
            out.add(".".join(parts))
    return out


def test_the_api_page_documents_every_public_module():
    documented = re.findall(r"^\.\. automodule:: (\S+)", (DOCS / "api.md").read_text(), re.M)
    assert len(documented) == len(set(documented)), "a module is documented twice"
    mods = _public_modules()
    assert {"tiltcas", "tiltcas.flight.simulator", "tiltcas.overactuated.controllers"} <= mods
    assert sorted(mods - set(documented)) == [], "public modules missing from docs/api.md"
    assert sorted(set(documented) - mods) == [], "docs/api.md names modules that do not exist"
