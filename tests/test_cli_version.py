"""``safe-explore --version``: prints ``safe-explore <version>`` and exits with status 0."""

from __future__ import annotations

import subprocess
import sys

import pytest

from safe_explore import _version
from safe_explore.cli import main


def test_version_option_prints_package_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    out, err = capsys.readouterr()
    assert out == f"safe-explore {_version.__version__}\n"
    assert err == ""


def test_version_reads_the_version_module(capsys, monkeypatch):
    monkeypatch.setattr(_version, "__version__", "9.8.7")
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out == "safe-explore 9.8.7\n"


def test_version_needs_no_command_and_other_commands_still_require_one(capsys):
    # the subcommand stays required without --version (argparse usage error, status 2)
    with pytest.raises(SystemExit) as exc:
        main([])
    assert exc.value.code == 2
    assert "required" in capsys.readouterr().err
    assert main(["list"]) == 0
    assert "quadrotor-sherpa" in capsys.readouterr().out


def test_version_from_a_subprocess():
    done = subprocess.run([sys.executable, "-m", "safe_explore.cli", "--version"],
                          capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr
    assert done.stdout == f"safe-explore {_version.__version__}\n"
