import json
import subprocess
import sys

import pytest

from tiltcas.cli import main

GAIT1 = ["--gait", "-0.1", "0.1", "-0.2", "0.1"]


def run_cli(args):
    """Run the CLI in a subprocess, as a user would."""
    return subprocess.run(
        [sys.executable, "-m", "tiltcas", *args], capture_output=True, text=True, timeout=120
    )


@pytest.mark.parametrize(
    "args, needle",
    [
        (["simulate", "--gait", "0.1", "0.2", "0.3"], "--gait"),
        (["simulate", "--gait", "0.1", "x", "0.3", "0.4"], "'x' is not a number"),
        (["simulate", *GAIT1, "--duration", "-1"], "duration"),
        (["simulate", *GAIT1, "--dt", "0"], "dt"),
        (["simulate", "--gait", "0.1", "nan", "0.3", "0.4"], "not a finite number"),
        (["simulate", *GAIT1, "--integrator", "euler"], "integrator"),
        (["simulate", *GAIT1, "--varpi-min", "-3"], "varpi_min"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(args, needle, capsys):
    with pytest.raises(SystemExit) as exc:
        code = main(args)
        raise SystemExit(code)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err and "Traceback" not in err


def test_simulate_json_contract(capsys):
    assert main(["simulate", *GAIT1, "--duration", "3", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["gait"] == [-0.1, 0.1, -0.2, 0.1]
    assert d["verdict"] in ("stable", "unstable")
    assert set(d["final"]) == {"phi", "theta", "psi", "Z"}
    assert set(d["max_abs_attitude"]) == {"phi", "theta", "psi"}
    assert len(d["min_abs_varpi"]) == 4 and isinstance(d["sign_change"], bool)
    assert {"cause", "t_fail"} <= set(d)
    ga = d["gain_analysis"]
    assert set(ga) == {"phi", "theta", "psi", "Z"}
    assert ga["phi"]["verdict"] == "marginal" and ga["Z"]["verdict"] == "hurwitz"
    assert len(ga["Z"]["poles"]) == 3


def test_simulate_gait2_reports_failure_and_plot(tmp_path):
    png = tmp_path / "g2.png"
    p = run_cli(["simulate", "--gait", "-0.15", "-0.1", "0.3", "-0.1", "--json", "--plot", str(png)])
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    assert d["verdict"] == "unstable" and 4.0 < d["t_fail"] < 5.0
    assert png.stat().st_size > 10_000


def test_help_lists_commands():
    p = run_cli(["--help"])
    assert p.returncode == 0 and "simulate" in p.stdout and "reproduce" in p.stdout


def test_plot_errors_are_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        raise SystemExit(main(["simulate", *GAIT1, "--duration", "1", "--plot", "x.xyz"]))
    assert exc.value.code == 2 and ".png" in capsys.readouterr().err
    blocker = tmp_path / "file"
    blocker.write_text("")
    code = main(["simulate", *GAIT1, "--duration", "1", "--plot", str(blocker / "sub" / "g.png")])
    err = capsys.readouterr().err.strip()
    # An unwritable output is bad input: refused before the flight, status 2 (docs/cli.md).
    assert code == 2 and len(err.splitlines()) == 1 and "Traceback" not in err and "is a file" in err


def test_reference_and_step_count_are_validated(capsys):
    assert main(["simulate", *GAIT1, "--reference", "2.0", "0", "0", "0"]) == 2
    assert "phi_r" in capsys.readouterr().err
    assert main(["simulate", *GAIT1, "--duration", "1e9", "--dt", "1e-9"]) == 2
    assert "steps" in capsys.readouterr().err


def test_version_is_the_installed_distribution(capsys):
    from importlib.metadata import version

    import tiltcas

    assert tiltcas.__version__ == version("tiltcas")
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0 and capsys.readouterr().out.strip() == f"tiltcas {version('tiltcas')}"
