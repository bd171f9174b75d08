"""Hostile inputs: whatever mesh file or USD text a user gives, wgps either loads it (and then every value it
read is finite and plausible) or stops with one :class:`WgpsError` line; never another exception.

(a) generated meshes (random, degenerate, non-finite, badly indexed, at any scale) through ``resolve_object``;
(b) mutated copies of ``scenes/task.usda`` and of the primitive object files through ``load_task`` and
``validate_stage``; (c) a few command-line runs that must end with a message, not a traceback.
No World is built in the fuzz loops (that takes seconds); the one command line that constructs a World
is refused before the World builds its model.
"""

from __future__ import annotations

import itertools
import math
import re
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from wgps.config import PROJECT_ROOT, SceneConfig
from wgps.errors import WgpsError
from wgps.scene import objects
from wgps.scene import stage as scene_stage
from wgps.scene.prims import SceneError
from wgps.scene.validate import validate_stage

#: No example database: it would be written into the repository (``.hypothesis/``).
FUZZ = dict(deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])

OBJECTS_DIR = PROJECT_ROOT / "scenes" / "objects"
TASK_TEXT = (PROJECT_ROOT / "scenes" / "task.usda").read_text().replace("@./objects/", f"@{OBJECTS_DIR}/")
FOCAL = re.search(r"focalLength = [0-9.]+", TASK_TEXT).group(0)  # whatever the stage's camera has
_names = itertools.count()


def one_line_or(fn):
    """``fn()``'s result, or None when it raised a WgpsError with a one-line message; any other exception
    propagates (and fails the test)."""
    try:
        result = fn()
        event("loads")
        return result
    except WgpsError as exc:
        event(f"refused: {type(exc).__name__}")
        message = str(exc)
        assert message.strip() and "\n" not in message, repr(message)
        assert "Traceback" not in message and len(message) < 3000, message[:300]
        return None


# -- (a) meshes ----------------------------------------------------------------------------------


def _fmt(x: float) -> str:
    return repr(float(x))  # nan, inf, -inf, 1e+30 all read back by trimesh's parsers


def write_mesh(path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Write the arrays as they are (no validation, so NaNs and bad indices reach the file)."""
    suffix = path.suffix
    if suffix == ".obj":
        lines = [f"v {' '.join(map(_fmt, v))}" for v in vertices]
        lines += [f"f {' '.join(str(int(i) + 1) for i in f)}" for f in faces]
    elif suffix == ".ply":
        lines = ["ply", "format ascii 1.0", f"element vertex {len(vertices)}"]
        lines += ["property float x", "property float y", "property float z", f"element face {len(faces)}"]
        lines += ["property list uchar int vertex_indices", "end_header"]
        lines += [" ".join(map(_fmt, v)) for v in vertices]
        lines += [f"3 {' '.join(str(int(i)) for i in f)}" for f in faces]
    else:  # ASCII STL: a triangle soup, so only valid indices can be written
        lines = ["solid fuzz"]
        for f in faces:
            lines += ["facet normal 0 0 0", "outer loop"]
            lines += [f"vertex {' '.join(map(_fmt, vertices[i]))}" for i in f]
            lines += ["endloop", "endfacet"]
        lines.append("endsolid fuzz")
    path.write_text("\n".join(lines) + "\n")


@st.composite
def meshes(draw):
    """(vertices, faces, scale) of a mesh, well-formed or not."""
    solid = st.sampled_from(["random", "box", "tetra"])
    kind = draw(st.one_of(solid, st.sampled_from(["collinear", "coplanar", "triangle", "duplicate"])))
    size = draw(st.sampled_from([30.0, 50.0, 1.0, 1e-4, 1e4, 1e30]))
    n = draw(st.integers(4, 24))
    unit = st.floats(-1.0, 1.0, allow_nan=False)
    if kind == "box":
        e = np.array(draw(st.lists(st.floats(0.05, 1.0), min_size=3, max_size=3)))
        v = np.array(list(itertools.product(*[(-x / 2, x / 2) for x in e]))) * size
        f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1]])
        f = np.vstack([f, [[2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]])
    elif kind == "tetra":
        v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float) * size
        f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    elif kind == "triangle":
        v = np.array(draw(st.lists(st.lists(unit, min_size=3, max_size=3), min_size=3, max_size=3))) * size
        f = np.array([[0, 1, 2]])
    else:
        v = np.array(draw(st.lists(st.lists(unit, min_size=3, max_size=3), min_size=n, max_size=n))) * size
        if kind == "collinear":
            v = np.outer(v[:, 0], draw(st.sampled_from([[1, 0, 0], [1, 1, 1], [0.3, -2, 5]])))
        elif kind == "coplanar":
            v[:, 2] = 0.5 * v[:, 0] - v[:, 1]
        elif kind == "duplicate":
            v[:] = v[0]
        m = draw(st.integers(1, 40))
        f = np.array(draw(st.lists(st.lists(st.integers(0, n - 1), min_size=3, max_size=3), min_size=m, max_size=m)))
    v = v.astype(np.float64)
    # One defect at most (the first choice, none, is what hypothesis tries first and shrinks to).
    defect = draw(st.one_of(st.just("none"), st.sampled_from(["poison", "index", "no faces"])))
    if defect == "poison":
        i, j = draw(st.integers(0, len(v) - 1)), draw(st.integers(0, 2))
        v[i, j] = draw(st.sampled_from([math.nan, math.inf, -math.inf, 1e30, -1e300]))
    elif defect == "index":
        f = f.copy()
        f[draw(st.integers(0, len(f) - 1)), draw(st.integers(0, 2))] = draw(st.sampled_from([len(v), len(v) + 7, -1]))
    elif defect == "no faces":
        f = f[:0]
    good = [0.05 / size, 0.1 / size, 0.02 / size]  # about 2-20 cm, whatever the mesh's units
    scale = draw(
        st.one_of(st.sampled_from(good), st.sampled_from([1e-6, 1e-9, 1.0, 1e3, 1e6, 0.0, -1.0, math.nan, math.inf]))
    )
    return v, f, scale


@settings(max_examples=200, **FUZZ)
@given(mesh=meshes(), suffix=st.sampled_from([".stl", ".obj", ".ply"]))
def test_mesh_files_load_or_fail_in_one_line(tmp_path_factory, mesh, suffix):
    """resolve_object on any mesh: a name and a USD layer whose object is finite, solid and 0.5-50 cm in
    size, or one WgpsError line."""
    from pxr import Sdf, Usd, UsdGeom

    vertices, faces, scale = mesh
    if suffix == ".stl" and faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
        suffix = ".obj"  # a triangle soup cannot refer to a missing vertex
    path = tmp_path_factory.getbasetemp() / f"mesh_{next(_names)}{suffix}"
    write_mesh(path, vertices, faces)
    result = one_line_or(lambda: objects.resolve_object(str(path), scale, 0.1))
    if result is None:
        return
    name, layer_id = result
    assert name == path.stem
    stage = Usd.Stage.Open(Sdf.Layer.Find(layer_id))
    points = np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath("/Object/geom")).GetPointsAttr().Get(), dtype=np.float64)
    assert np.isfinite(points).all()
    lo, hi = objects.OBJECT_SIZE_RANGE
    assert lo * 0.999 <= np.ptp(points, axis=0).min() and np.ptp(points, axis=0).max() <= hi * 1.001
    import trimesh

    assert trimesh.Trimesh(points).convex_hull.volume > 0  # qhull accepts what the checks passed


def test_mesh_messages_name_the_rule(tmp_path):
    """The typical broken meshes: each message names the file and the rule it breaks."""
    tri = tmp_path / "tri.stl"
    write_mesh(tri, np.array([[0, 0, 0], [30, 0, 0], [0, 30, 0.0]]), np.array([[0, 1, 2]]))
    with pytest.raises(objects.ObjectError, match=r"tri\.stl is degenerate"):
        objects.resolve_object(str(tri), 0.001)
    box = np.array(list(itertools.product((-15.0, 15.0), repeat=3)))
    faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6]])
    nan = tmp_path / "nan.obj"
    write_mesh(nan, np.vstack([box, [[math.nan, 0, 0]]]), np.vstack([faces, [[0, 1, 8]]]))
    with pytest.raises(objects.ObjectError, match=r"nan\.obj: 1 of 9 vertices are not finite"):
        objects.resolve_object(str(nan), 0.001)
    ok = tmp_path / "cube.ply"
    write_mesh(ok, box, faces)
    with pytest.raises(
        objects.ObjectError, match=r"0\.03 x 0\.03 x 0\.03 mm, each side must be 5-500 mm.*object_scale"
    ):
        objects.resolve_object(str(ok), 1e-6)
    with pytest.raises(objects.ObjectError, match="object_scale must be a finite number > 0"):
        objects.resolve_object(str(ok), math.nan)
    bad_index = tmp_path / "index.obj"
    write_mesh(bad_index, box, np.vstack([faces, [[0, 1, 40]]]))
    with pytest.raises(objects.ObjectError, match=r"index\.obj, line 17: face vertex 41 does not exist"):
        objects.resolve_object(str(bad_index), 0.001)
    assert objects.resolve_object(str(ok), 0.001)[0] == "cube"
    # The size rule applies to a user mesh when the stage is loaded, too (it used to apply only to the stage's own).
    with pytest.raises(WgpsError, match="each side must be 5-500 mm"):
        scene_stage.load_task(SceneConfig(object=str(ok), object_scale=1.0))


def test_usd_object_file_mesh_is_checked(tmp_path):
    """An object file's mesh gets the checks a mesh file gets, and the message names the object file."""
    text = (OBJECTS_DIR / "duck.usda").read_text()
    nan = tmp_path / "duck_nan.usda"
    nan.write_text(re.sub(r"(point3f\[\] points = \[\()[^,]+", r"\g<1>nan", text, count=1))
    with pytest.raises(WgpsError, match=r"duck_nan\.usda: mesh /World/Object/geom: 1 of \d+ vertices are not finite"):
        scene_stage.load_task(SceneConfig(object=str(nan)))
    index = tmp_path / "duck_index.usda"
    index.write_text(re.sub(r"(int\[\] faceVertexIndices = \[)\d+", r"\g<1>99999", text, count=1))
    with pytest.raises(WgpsError, match=r"duck_index\.usda: mesh /World/Object/geom: 1 face\(s\) use vertex indices"):
        scene_stage.load_task(SceneConfig(object=str(index)))
    tiny = tmp_path / "tiny_cube.usda"
    tiny.write_text((OBJECTS_DIR / "cube.usda").read_text().replace("double size = 0.05", "double size = 0.0001"))
    with pytest.raises(WgpsError, match=r"tiny_cube\.usda is 0\.1 x 0\.1 x 0\.1 mm, each side must be 5-500 mm"):
        scene_stage.load_task(SceneConfig(object=str(tiny)))


# -- (b) USD text ------------------------------------------------------------------------------------

NUMBER = re.compile(r"(?<![\w.])-?\d+(?:\.\d+)?(?:e-?\d+)?(?![\w.])")
BAD_NUMBERS = ["nan", "0", "-1", "1e30", "-1e30", "inf", "-inf", "1e-30", "0.5", "150", "1.5"]


@st.composite
def mutated(draw, text: str):
    """``text`` with 1-3 mutations: a number replaced, a line deleted or duplicated, two tokens swapped, or
    the text truncated."""
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(["number", "number", "number", "delete", "duplicate", "swap", "truncate"]))
        if op == "number":
            spans = [m.span() for m in NUMBER.finditer(text)]
            if spans:
                a, b = draw(st.sampled_from(spans))
                text = text[:a] + draw(st.sampled_from(BAD_NUMBERS)) + text[b:]
        elif op in ("delete", "duplicate"):
            lines = text.splitlines(keepends=True)
            if not lines:
                continue
            i = draw(st.integers(0, len(lines) - 1))
            lines[i : i + 1] = [] if op == "delete" else [lines[i], lines[i]]
            text = "".join(lines)
        elif op == "swap":
            tokens = re.split(r"(\s+)", text)
            words = [i for i, t in enumerate(tokens) if t and not t.isspace()]
            if len(words) >= 2:
                i, j = draw(st.sampled_from(words)), draw(st.sampled_from(words))
                tokens[i], tokens[j] = tokens[j], tokens[i]
                text = "".join(tokens)
        else:
            text = text[: draw(st.integers(0, len(text)))]
    return text


def check_task(task: scene_stage.TaskScene) -> None:
    """What a loaded task holds is finite and plausible."""
    cam = task.camera
    assert 0 < cam.vertical_fov < math.pi
    assert cam.width is None or (cam.width >= 8 and cam.height >= 8)
    for m in (cam.camera_to_world, task.robot_base, task.object_placement):
        assert np.isfinite(m).all()
    assert np.isclose(np.linalg.norm(task.light_direction), 1.0)
    assert task.initial_q.shape == (7,) and np.isfinite(task.initial_q).all()
    assert np.isfinite(task.table_top_z)
    assert objects.OBJECT_MASS_RANGE[0] <= task.object_mass <= objects.OBJECT_MASS_RANGE[1]
    assert objects.size_problem(task.object_mesh.vertices, "object") is None


def load_and_validate(path) -> None:
    """validate_stage and load_task agree: no problems <=> the task loads."""
    stage = one_line_or(lambda: scene_stage._open_stage(path))
    problems = validate_stage(stage, path) if stage is not None else None
    for p in problems or []:
        assert isinstance(p, str) and p.strip() and "\n" not in p, repr(p)
    task = one_line_or(lambda: scene_stage.load_task(SceneConfig(stage=str(path))))
    if stage is not None:
        assert (task is not None) == (not problems), problems
    if task is not None:
        check_task(task)


@settings(max_examples=100, **FUZZ)
@given(text=mutated(TASK_TEXT))
def test_mutated_task_stage(tmp_path_factory, text):
    path = tmp_path_factory.getbasetemp() / f"task_{next(_names)}.usda"
    path.write_text(text)
    load_and_validate(path)


@pytest.mark.parametrize(
    "line", ["float3[] xformOp:translate = [(0, 0, 0.025)]", "kilogramsPerUnit xformOp:translate = (0, 0, 0.025)"]
)
def test_an_object_whose_transform_usd_cannot_evaluate_is_one_line(tmp_path, line):
    """Found by a fresh draw of the mutation test below (a swap of two words, about 1 in 1500 of its
    examples): an xformOp of the wrong value type on the object's geom raised pxr's own error through
    ``--scene.object``, while the same file referenced by a stage gave one line."""
    text = (OBJECTS_DIR / "cube.usda").read_text()
    assert "double3 xformOp:translate = (0, 0, 0.025)" in text
    obj = tmp_path / "cube.usda"
    obj.write_text(text.replace("double3 xformOp:translate = (0, 0, 0.025)", line))
    with pytest.raises(SceneError) as err:
        scene_stage.load_task(SceneConfig(object=str(obj)))
    assert str(err.value).startswith(f"object {obj}: /World/Object/geom: USD cannot evaluate its transform: USD: ")
    assert "\n" not in str(err.value)


@settings(max_examples=60, **FUZZ)
@given(name=st.sampled_from(["cube", "cylinder", "sphere"]), data=st.data())
def test_mutated_object_file(tmp_path_factory, name, data):
    """A mutated object file as ``--scene.object``, and referenced by the stage in place of its own."""
    text = data.draw(mutated((OBJECTS_DIR / f"{name}.usda").read_text()))
    obj = tmp_path_factory.getbasetemp() / f"{name}_{next(_names)}.usda"
    obj.write_text(text)
    task = one_line_or(lambda: scene_stage.load_task(SceneConfig(object=str(obj))))
    if task is not None:
        check_task(task)
    stage = tmp_path_factory.getbasetemp() / f"task_{next(_names)}.usda"
    stage.write_text(TASK_TEXT.replace(f"@{OBJECTS_DIR}/cylinder.usda@", f"@{obj}@"))
    load_and_validate(stage)


def _bad_stage(tmp_path, name: str, old: str, new: str):
    assert old in TASK_TEXT
    path = tmp_path / name
    path.write_text(TASK_TEXT.replace(old, new, 1))
    return path


def test_stage_messages_name_value_and_place(tmp_path):
    f0 = _bad_stage(tmp_path, "f0.usda", FOCAL, "focalLength = 0")
    assert validate_stage(scene_stage._open_stage(f0)) == [
        "camera /World/Camera.focalLength = 0.0: must be a finite number > 0 [mm]"
    ]
    tiny = _bad_stage(tmp_path, "f_tiny.usda", FOCAL, "focalLength = 1e-30")  # found by the stage fuzz test
    [problem] = validate_stage(scene_stage._open_stage(tiny))
    assert problem.startswith("camera /World/Camera: vertical field of view 180 degrees") and "under 170" in problem
    syntax = _bad_stage(tmp_path, "syntax.usda", 'def Xform "Robot"', 'def Xform "Robot" oops')
    line = syntax.read_text().splitlines().index('    def Xform "Robot" oops') + 1
    with pytest.raises(SceneError, match=rf"syntax\.usda, line {line}, column \d+: Expected }}"):
        scene_stage.load_task(SceneConfig(stage=str(syntax)))
    friction = _bad_stage(tmp_path, "mu.usda", "physics:staticFriction = 0.8", "physics:staticFriction = -1")
    with pytest.raises(SceneError, match=r"TableMaterial\.physics:staticFriction = -1\.0: must be >= 0"):
        scene_stage.load_task(SceneConfig(stage=str(friction)))
    # found by the stage fuzz test: pxr raised its own error wherever the table's transform was computed
    xf = _bad_stage(
        tmp_path, "xf.usda", "double3 xformOp:translate = (0.8", "horizontalAperture xformOp:translate = (0.8"
    )
    assert validate_stage(scene_stage._open_stage(xf)) == [
        "/World/Table: USD cannot evaluate its transform: USD: Invalid combination of opType (TypeTranslate) and "
        "opVal ((0.8, -0.3, 0.725))."
    ]
    with pytest.raises(SceneError, match=r"xf\.usda: /World/Table: USD cannot evaluate its transform"):
        scene_stage.load_task(SceneConfig(stage=str(xf)))


def test_declared_resolution_is_read(tmp_path):
    """The stage's wgps:resolution is read (a World compares it with the config: see the command-line test)."""
    path = _bad_stage(tmp_path, "wide.usda", "(150, 150)", "(320, 240)")
    path.write_text(path.read_text().replace("horizontalAperture = 20.955", "horizontalAperture = 27.94"))
    cam = scene_stage.load_task(SceneConfig(stage=str(path))).camera
    assert (cam.width, cam.height) == (320, 240)
    undeclared = _bad_stage(tmp_path, "plain.usda", "        custom int2 wgps:resolution = (150, 150)\n", "")
    assert scene_stage.load_task(SceneConfig(stage=str(undeclared))).camera.width is None


# -- (c) command lines ---------------------------------------------------------------------------------


@pytest.mark.slow
def test_command_lines_print_one_error_line(tmp_path):
    """Bad stages and meshes end the commands with a message and a non-zero status, never a traceback."""
    f0 = _bad_stage(tmp_path, "f0.usda", FOCAL, "focalLength = 0")
    syntax = _bad_stage(tmp_path, "syntax.usda", "float focalLength", "float focalLength focalLength")
    wide = _bad_stage(tmp_path, "wide.usda", "(150, 150)", "(320, 240)")
    wide.write_text(wide.read_text().replace("horizontalAperture = 20.955", "horizontalAperture = 27.94"))
    tri = tmp_path / "flat.stl"
    write_mesh(tri, np.array([[0, 0, 0], [30, 0, 0], [0, 30, 0.0]]), np.array([[0, 1, 2]]))
    nan = tmp_path / "nan.obj"
    write_mesh(nan, np.array([[0, 0, 0], [30, 0, 0], [0, 30, 0], [0, 0, math.nan]]), np.array([[0, 1, 2], [0, 1, 3]]))
    inspect = [sys.executable, "-m", "wgps", "inspect"]
    demo = [sys.executable, "-m", "wgps", "demo", "--out", str(tmp_path / "demo"), "--no-record"]
    runs = {
        "validate f0": (inspect + [str(f0), "--validate"], 1, "invalid: camera /World/Camera.focalLength = 0.0"),
        "validate syntax": (inspect + [str(syntax), "--validate"], 1, "syntax.usda, line"),
        # World() refuses the stage's 320x240 camera against the config's 150x150 images, before building.
        "inspect wide": (inspect + [str(wide)], 2, "320x240 but the config renders 150x150"),
        "demo flat": (demo + ["--objects", str(tri), "--scene.object_scale", "0.001"], 2, "error: mesh "),
        "demo nan": (demo + ["--objects", str(nan), "--scene.object_scale", "0.001"], 2, "error: mesh "),
    }
    procs = {
        k: subprocess.Popen(cmd, cwd=PROJECT_ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for k, (cmd, _, _) in runs.items()
    }
    outputs = {}
    for key, proc in procs.items():
        out, err = proc.communicate(timeout=300)
        outputs[key] = out + err
        _, code, expected = runs[key]
        assert proc.returncode == code, (key, out, err)
        assert "Traceback" not in err, (key, err)
        assert expected in out + err, (key, out, err)
        errors = [line for line in err.splitlines() if line.startswith("error:")]
        assert len(errors) == (1 if code == 2 else 0), (key, err)
    assert "run with --camera.width 320 --camera.height 240" in outputs["inspect wide"]
