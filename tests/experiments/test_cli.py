"""experiments.core.cli: an override of a field the config does not have is one line and exit status 2."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from configs import synthetic
from experiments.core import cli

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SYNTHETIC = os.path.join(REPO, "configs", "synthetic.py")


@pytest.fixture(scope="module")
def fields():
    return cli.known_paths(synthetic.get_config())


@pytest.mark.parametrize("path, closest", [
    ("lr", "optimizer.learning_rate"),  # the initials of the last part
    ("learning_rate", "optimizer.learning_rate"),  # the last part, at the wrong level
    ("optimizer.lerning_rate", "optimizer.learning_rate"),  # spelling, nested
    ("optimiser.learning_rate", "optimizer.learning_rate"),
    ("batchsize", "batch_size"),
    ("model.widht", "model.width"),
    ("modle", "model"),
])
def test_closest_fields(fields, path, closest):
    assert cli.closest_fields(path, fields)[0] == closest


def test_message_is_one_line(fields):
    assert (cli.unknown_field_message("config", "lr", fields, "configs/synthetic.py")
            == "--config.lr: no such field; did you mean optimizer.learning_rate?")
    assert (cli.unknown_field_message("config", "xyzzy", fields, "configs/synthetic.py")
            == "--config.xyzzy: no such field in configs/synthetic.py")


def test_override_paths():
    argv = ["prog", "--config=c.py", "--config.lr=1", "--noconfig.restore_best", "-config.model.width", "0.5",
            "--configs.x=1", "--workdir=w"]
    assert cli.override_paths("config", argv) == ["lr", "restore_best", "model.width"]


def test_parser_accepts_known_fields_and_exits_on_unknown(monkeypatch, capsys):
    parser = cli._CheckedConfigFileParser(name="config", lock_config=True)
    monkeypatch.setattr(sys, "argv", ["prog", f"--config={SYNTHETIC}", "--config.optimizer.learning_rate=1",
                                      "--config.model=...", "--noconfig.restore_best"])
    assert parser.parse(SYNTHETIC).optimizer.learning_rate == synthetic.get_config().optimizer.learning_rate
    monkeypatch.setattr(sys, "argv", ["prog", f"--config={SYNTHETIC}", "--config.optimizer.lerning_rate=1"])
    with pytest.raises(SystemExit) as exit_info:
        parser.parse(SYNTHETIC)
    assert exit_info.value.code == 2
    assert capsys.readouterr().err == ("--config.optimizer.lerning_rate: no such field; "
                                       "did you mean optimizer.learning_rate?\n")


def _run(module: str, *args: str, cwd: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=REPO, JAX_PLATFORMS="cpu")
    return subprocess.run([sys.executable, "-m", module, *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=300)


@pytest.mark.slow
@pytest.mark.parametrize("module, flag, line", [
    ("experiments.train", "--config.lr=1", "--config.lr: no such field; did you mean optimizer.learning_rate?"),
    ("experiments.lambda_analysis", "--config.optimizer.lerning_rate=1",
     "--config.optimizer.lerning_rate: no such field; did you mean optimizer.learning_rate?"),
])
def test_entry_point_refuses_unknown_field(tmp_path, module, flag, line):
    out = tmp_path / "run"
    out_flag = "--workdir" if module == "experiments.train" else "--output_dir"
    proc = _run(module, f"--config={SYNTHETIC}", f"{out_flag}={out}", flag, cwd=REPO)
    output = proc.stdout + proc.stderr
    assert proc.returncode == 2, output
    assert "Traceback" not in output
    assert proc.stderr.strip().splitlines()[-1] == line
    assert [text for text in output.splitlines() if "no such field" in text] == [line]
    assert not out.exists()  # refused while absl parses the flags, before main
