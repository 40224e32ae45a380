"""The scene: one schema, from which parsing, validation, echo and overrides follow.

The public surface is :mod:`solver.scene.load`'s; the parts live beside it:
:mod:`solver.scene.schema` (the machinery of keys and sections), :mod:`solver.scene.records`
(the typed, validated records), :mod:`solver.scene.rules` (checks across keys) and
:mod:`solver.scene.overrides` (``--set KEY=VALUE``).
"""

from solver.scene.load import (
    SCHEMA,
    SECTIONS,
    MeshSpec,
    Scene,
    SceneError,
    apply_changes,
    key_table,
    load_scene,
    parse_scene,
    read_toml,
    scene_problems,
    with_changes,
    with_overrides,
)

__all__ = ["SCHEMA", "SECTIONS", "MeshSpec", "Scene", "SceneError", "apply_changes", "key_table",
           "load_scene", "parse_scene", "read_toml", "scene_problems", "with_changes",
           "with_overrides"]
