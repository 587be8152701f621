"""Shared harness of the real-scene builder tests (``test_cambridge_landmarks.py``, ``test_seven_scenes.py``).

Test folders are not packages (``--import-mode=importlib``), so the test files put this folder on
``sys.path`` and ``import builder_harness``.
"""

from __future__ import annotations

import pathlib
from types import ModuleType
from unittest import mock

import tensorflow_datasets as tfds


def _graph_session(self, *args, **kwargs):
    """tf.test.TestCase.test_session: a graph-mode context manager the TFDS harness uses, not a test."""
    return tfds.testing.DatasetBuilderTestCase.test_session(self, *args, **kwargs)


_graph_session.__test__ = False  # keeps pytest from collecting (and skipping) it


def dummy_data_test_cases(
    builder_cls: type, expected_splits: dict[str, dict[str, int]], prefix: str
) -> dict[str, type]:
    """``{class name: TFDS DatasetBuilderTestCase}``, one per config, checking ``expected_splits`` on dummy_data/.

    Put them in the test module's globals so that pytest collects them.
    """
    cases = {}
    for config_name, splits in expected_splits.items():
        name = f"{prefix}_{config_name}"
        cases[name] = type(
            name,
            (tfds.testing.DatasetBuilderTestCase,),
            {
                "DATASET_CLASS": builder_cls,
                "BUILDER_CONFIG_NAMES_TO_TEST": [config_name],
                "SPLITS": splits,
                "__doc__": f"TFDS builder checks of config {config_name} on dummy_data/ (counts after cleaning).",
                "test_session": _graph_session,
            },
        )
    return cases


def preparer(dataset: str):
    """``prepare(config, data_dir, manual_dir)``: prepares ``dataset/config`` and returns the builder."""

    def prepare(config: str, data_dir: pathlib.Path, manual_dir: pathlib.Path | None) -> tfds.core.DatasetBuilder:
        builder = tfds.builder(f"{dataset}/{config}", data_dir=data_dir)
        builder.download_and_prepare(download_config=tfds.download.DownloadConfig(manual_dir=manual_dir))
        return builder

    return prepare


def prepare_with_download(
    dataset: str, config: str, root: pathlib.Path, outcome: pathlib.Path | Exception
) -> tuple[tfds.core.DatasetBuilder, list[str]]:
    """Prepares ``dataset/config`` in ``root/data`` with an empty manual dir; returns the builder and the URLs
    fetched. The download returns the folder ``outcome`` (as if extracted there), or raises ``outcome``."""
    urls = []

    def download_and_extract(self, url):
        urls.append(url)
        if isinstance(outcome, Exception):
            raise outcome
        return outcome

    with mock.patch.object(tfds.download.DownloadManager, "download_and_extract", download_and_extract):
        builder = preparer(dataset)(config, root / "data", manual_dir=root / "empty_manual")
    return builder, urls


def examples(builder: tfds.core.DatasetBuilder, split: str) -> dict[str, dict]:
    """The prepared ``split`` as ``{image_path: example}`` (read through the ArrayRecord copy)."""
    source = builder.as_data_source(split=split)
    return {source[i]["image_path"].decode(): source[i] for i in range(len(source))}


def assert_generator_writes_the_committed_dummy_data(generator: ModuleType, tmp_path: pathlib.Path, monkeypatch):
    """Runs ``generator.main()`` into ``tmp_path`` and asserts it writes ``generator.DUMMY_DIR`` byte for byte."""
    committed_dir = pathlib.Path(generator.DUMMY_DIR)
    monkeypatch.setattr(generator, "DUMMY_DIR", tmp_path / "dummy")
    generator.main()

    def files(root: pathlib.Path) -> dict[str, bytes]:
        return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}

    written, committed = files(tmp_path / "dummy"), files(committed_dir)
    assert sorted(written) == sorted(committed)
    for path, data in written.items():
        assert data == committed[path], path
