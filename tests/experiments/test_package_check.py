"""The entry points stop at once, with a message saying why, when ``import datasets`` is another package."""

from __future__ import annotations

import os
import subprocess
import sys

from conftest import REPO


def _import_experiments(cwd, pythonpath: list[str]) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(pythonpath))
    return subprocess.run([sys.executable, "-c", "import experiments.train"], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)


def test_a_shadowing_datasets_package_is_named_with_the_fix(tmp_path):
    fake = tmp_path / "site" / "datasets"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("load_dataset = None  # stands in for Hugging Face's package\n")
    proc = _import_experiments(tmp_path, [str(tmp_path / "site"), REPO])
    assert proc.returncode != 0
    message = proc.stderr.strip().splitlines()[-1]
    assert message.startswith("ImportError: `import datasets` resolves to " + str(fake / "__init__.py"))
    assert "not cga-posenet's datasets package" in message and "pip uninstall datasets" in message


def test_our_datasets_package_passes_the_check():
    from experiments import check_datasets_package

    check_datasets_package()  # raises ImportError otherwise
    import datasets

    assert os.path.dirname(datasets.__file__) == os.path.join(REPO, "datasets")
