"""Object lists of the evaluation and of training: part sets expand, paths anywhere pass, other names fail."""

from __future__ import annotations

import pytest

from wgps.errors import WgpsError
from wgps.evaluate.options import object_list, output_stem
from wgps.scene.objects import resolve_object
from wgps.scene.parts import part_set


def test_part_set_expands_to_its_parts():
    objects = object_list("parts-test")
    assert objects == [str(p) for p in part_set("parts-test")] and len(objects) == 14
    assert object_list("cylinder, parts-test,cylinder") == ["cylinder", *objects]


def test_unknown_name_is_one_readable_error():
    sets = "parts-dev, parts-primitives, parts-shapes, parts-test"
    with pytest.raises(WgpsError, match=rf"unknown object 'bogus': .*cylinder.*{sets}.*\.stl"):
        object_list("cylinder,bogus")
    with pytest.raises(WgpsError, match="names no object"):
        object_list(" , ")


def test_mesh_path_outside_the_repo_is_accepted_with_a_safe_name(tmp_path):
    import trimesh

    mesh = tmp_path / "my box.obj"
    trimesh.creation.box(extents=(0.03, 0.04, 0.05)).export(mesh)
    assert object_list(str(mesh)) == [str(mesh)]
    assert resolve_object(str(mesh))[0] == "my box"
    used: set[str] = set()
    assert [output_stem(str(mesh), used) for _ in range(2)] == ["my_box", "my_box_2"]  # no separators, unique
