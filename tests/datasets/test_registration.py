"""Importing ``datasets`` registers every pose builder with TFDS under its documented name."""

from __future__ import annotations

import tensorflow_datasets as tfds

import datasets  # noqa: F401


EXPECTED_CONFIGS = {
    "cambridge_landmarks": {"kings_college", "old_hospital", "shop_facade", "st_marys_church", "great_court", "street"},
    "seven_scenes": {"chess", "fire", "heads", "office", "pumpkin", "redkitchen", "stairs"},
    "synthetic_scene": {"courtyard", "room", "courtyard_unlike", "courtyard_small", "courtyard_many_walks"},
}


def test_all_builders_and_configs_are_found_by_name():
    for name, configs in EXPECTED_CONFIGS.items():
        assert name in tfds.list_builders(with_community_datasets=False)
        assert {c.name for c in tfds.builder_cls(name).BUILDER_CONFIGS} == configs
        for config in configs:
            builder = tfds.builder(f"{name}/{config}")
            assert builder.builder_config.name == config


def test_every_builder_declares_the_shared_pose_features():
    from datasets.features import pose_features

    expected = pose_features().get_serialized_info()
    for name, configs in EXPECTED_CONFIGS.items():
        builder = tfds.builder(f"{name}/{sorted(configs)[0]}")
        assert builder.info.features.get_serialized_info() == expected, name


def test_shared_scene_builder_base_is_not_a_dataset():
    from datasets import scene_builder

    assert "scene_builder" not in tfds.list_builders(with_community_datasets=False)
    assert all(issubclass(tfds.builder_cls(name), scene_builder.SceneBuilder)
               for name in ("cambridge_landmarks", "seven_scenes"))


def test_every_builder_version_has_a_release_note():
    for name in EXPECTED_CONFIGS:
        cls = tfds.builder_cls(name)
        assert str(cls.VERSION) in cls.RELEASE_NOTES, name
        assert max(tfds.core.Version(v) for v in cls.RELEASE_NOTES) == cls.VERSION, name
