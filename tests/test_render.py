"""The render stage (skinning.render) and its writers (skinning.exchange.video), under OSMesa.

Skipped as a whole when libOSMesa is not installed (``make osmesa`` installs libosmesa6) or no
offscreen GL context can be created; on a set-up machine and in CI every test runs.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from skinning.errors import MocapskinError

from conftest import ROOT, SAMPLES, needs_gl

pytestmark = needs_gl()

render = pytest.importorskip("skinning.render")
video = pytest.importorskip("skinning.exchange.video")

SIZE = (320, 240)


def _python(code: str) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter (a clean sys.modules and numpy namespace)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("PYOPENGL_PLATFORM", None)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env=env,
                          timeout=120)


@pytest.fixture(scope="module")
def gl():
    """Skip the module's rendering tests when no OSMesa context can be made here."""
    try:
        with render.Renderer(np.array([[0, 1, 2]]), 3, ["probe"], size=(16, 16)) as probe:
            probe.render_frame([np.eye(3)], 0, 0.0)
    except MocapskinError as error:
        pytest.skip(f"no offscreen GL context: {error}")
    return "osmesa"


@pytest.fixture(scope="module")
def body():
    """samples/body.obj as (triangles (T, 3) int, vertices (V, 3) float64); metres, Y up."""
    from skinning.exchange.meshes import load_mesh
    from skinning.geometry import triangulate

    mesh = load_mesh(SAMPLES / "body.obj")
    return triangulate(mesh.face_offsets, mesh.face_vertices), mesh.vertices


def _swayed(vertices: np.ndarray, amount: float = 0.08) -> np.ndarray:
    """The body bent sideways, more towards the head."""
    v = vertices.copy()
    height = (v[:, 1] - v[:, 1].min()) / np.ptp(v[:, 1])
    v[:, 0] += amount * np.sin(3 * height) * height
    return v


def _panel(image: np.ndarray, k: int, width: int) -> np.ndarray:
    return image[:, k * width:(k + 1) * width]


# --- the two pyrender traps ----------------------------------------------------------------


def test_pyopengl_is_new_enough(gl):
    import OpenGL
    from OpenGL import osmesa

    assert render._version(OpenGL.__version__) >= render.MIN_PYOPENGL, (
        f"PyOpenGL {OpenGL.__version__} < 3.1.5: pyrender's pin came back; run make setup")
    assert hasattr(osmesa, "OSMesaCreateContextAttribs")


def test_old_pyopengl_is_refused_with_the_fix(monkeypatch):
    assert render._version("3.1.10") > render._version("3.1.5")       # not a string comparison
    assert render._version("3.1.5") == (3, 1, 5)
    assert render._version("3.1.7rc1") == (3, 1, 7)
    render.check_pyopengl("3.1.5")
    render.check_pyopengl("3.1.10")
    with pytest.raises(MocapskinError, match="make setup"):
        render.check_pyopengl("3.1.0")
    import OpenGL

    monkeypatch.setattr(OpenGL, "__version__", "3.1.0")
    with pytest.raises(MocapskinError, match=r"PyOpenGL 3\.1\.0 is too old.*make setup"):
        render.load_pyrender("osmesa")


def test_numpy_infty_restored_only_when_missing_and_mesh_bounds_work():
    code = """
import json, sys
import numpy as np
had = hasattr(np, "infty")
import skinning.render as render
assert not hasattr(np, "infty") or had, "importing skinning.render must not touch numpy"
pr = render.load_pyrender("osmesa")
mesh = pr.Mesh([pr.Primitive(positions=np.array([[0, 0, 0], [1, 2, 0], [0, 1, 3.0]]), indices=[[0, 1, 2]])])
print(json.dumps({"had": had, "infty": float(np.infty), "bounds": mesh.bounds.tolist()}))
"""
    result = _python(code)
    assert result.returncode == 0, result.stderr
    out = json.loads(result.stdout)
    if int(np.__version__.split(".")[0]) >= 2:
        assert not out["had"], "NumPy 2 without np.infty is the case this guards"
    assert out["infty"] == float("inf")
    assert out["bounds"] == [[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]]
    # an np.infty that exists is left alone
    kept = _python("""
import numpy as np
mine = float("inf")
np.infty = mine
import skinning.render as render
render.load_pyrender("osmesa")
print(np.infty is mine)
""")
    assert kept.returncode == 0, kept.stderr
    assert kept.stdout.strip() == "True"


def test_importing_the_cli_and_the_render_module_loads_no_opengl():
    result = _python("""
import sys
import cli.main, skinning.render, skinning.exchange.video
heavy = sorted({m.split('.')[0] for m in sys.modules} & {'OpenGL', 'pyrender', 'pyglet', 'matplotlib'})
print(' '.join(heavy) or 'none')
import os
print(os.environ.get('PYOPENGL_PLATFORM', 'unset'))
""")
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["none", "unset"]


# --- a missing GL library: one line --------------------------------------------------------


def test_context_failure_is_one_line_naming_the_package(gl, monkeypatch):
    def broken(pyrender, width, height):
        raise RuntimeError("OSMesaCreateContextAttribs returned NULL\n(no software rasteriser)")

    monkeypatch.setattr(render, "_new_offscreen", broken)
    with pytest.raises(MocapskinError) as caught:
        render.Renderer(np.array([[0, 1, 2]]), 3, ["A"])
    message = str(caught.value)
    assert "\n" not in message
    assert "libosmesa6" in message and "OSMesaCreateContextAttribs returned NULL" in message


def test_missing_osmesa_library_is_one_line_naming_the_package():
    # A fresh interpreter in which libOSMesa cannot be loaded, as on a machine without libosmesa6.
    result = _python("""
import ctypes
real = ctypes.CDLL.__init__
def refuse(self, name, *args, **kwargs):
    if name and "OSMesa" in str(name):
        raise OSError(f"{name}: cannot open shared object file: No such file or directory")
    return real(self, name, *args, **kwargs)
ctypes.CDLL.__init__ = refuse
import numpy as np
from skinning.errors import MocapskinError
from skinning.render import Renderer
try:
    Renderer(np.array([[0, 1, 2]]), 3, ["A"])
except MocapskinError as error:
    print("MocapskinError:", error)
""")
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert len(lines) == 1 and lines[0].startswith("MocapskinError: ")
    assert "libosmesa6" in lines[0] and "PYOPENGL_PLATFORM=osmesa" in lines[0]


def test_switching_platform_in_one_process_is_refused(gl):
    with pytest.raises(MocapskinError, match="already loaded"):
        render.load_pyrender("egl")
    with pytest.raises(MocapskinError, match="unknown GL platform"):
        render.load_pyrender("glx")


# --- pixels --------------------------------------------------------------------------------


def test_character_covers_a_sensible_part_of_each_panel(gl, body):
    faces, v = body
    hidden = v - [0.0, 100.0, 0.0]                     # far below the ground: this panel shows only background
    with render.Renderer(faces, len(v), ["same", "same"], size=SIZE, camera="fixed") as r:
        r.fit_fixed(v.min(axis=0), v.max(axis=0))
        image = r.render_frame([v, hidden], 3, 0.025)
    W = r.width
    character = np.any(_panel(image, 0, W) != _panel(image, 1, W), axis=2)
    assert 0.03 < character.mean() < 0.60
    rows, cols = np.nonzero(character)
    # framed: the character's box is inside the panel and fills much of its height
    assert rows.min() > 0 and rows.max() < r.height - 1 and cols.min() > 0 and cols.max() < W - 1
    assert np.ptp(rows) > 0.5 * r.height


def test_identical_panels_identical_pixels_different_positions_differ(gl, body):
    faces, v = body
    with render.Renderer(faces, len(v), ["LBS", "LBS", "LBS"], size=SIZE) as r:
        image = r.render_frame([v, v, _swayed(v)], 7, 0.1)
    W = r.width
    assert image.shape == (r.height, 3 * W, 3) and image.dtype == np.uint8
    np.testing.assert_array_equal(_panel(image, 0, W), _panel(image, 1, W))
    changed = np.any(_panel(image, 0, W) != _panel(image, 2, W), axis=2).mean()
    assert changed > 0.01


def test_vertex_buffers_follow_the_positions_every_frame(gl, body):
    # pyrender keeps a primitive's first upload (its issue #43): the in-place update must show
    # the new positions, and match rebuilding the mesh nodes or the whole scene.
    faces, v = body
    frames = [v, _swayed(v), _swayed(v, -0.1)]
    images = {}
    for update in render.UPDATES:
        with render.Renderer(faces, len(v), ["LBS"], size=SIZE, camera="fixed", update=update) as r:
            r.fit_fixed(v.min(axis=0) - 0.1, v.max(axis=0) + 0.1)
            images[update] = [r.render_frame([f], i, i / 30) for i, f in enumerate(frames)]
    first, second, third = images["in-place"]
    assert np.any(first != second) and np.any(second != third)
    for update in ("mesh", "scene"):
        for a, b in zip(images["in-place"], images[update]):
            np.testing.assert_array_equal(a, b)


def test_same_input_gives_the_same_png_bytes(gl, body, tmp_path):
    faces, v = body
    frames = [v, _swayed(v)]

    def pngs():
        with render.Renderer(faces, len(v), ["LBS", "DQBS"], size=SIZE, diff=True) as r:
            return [video.png_bytes(r.render_frame([v, f], i, i / 30)) for i, f in enumerate(frames)]

    first, again = pngs(), pngs()
    assert first == again
    assert first[0] != first[1]
    path = tmp_path / "frame.png"
    video.write_png(path, np.zeros((4, 6, 3), np.uint8))
    data = path.read_bytes()
    assert data == video.png_bytes(np.zeros((4, 6, 3), np.uint8))
    assert b"tIME" not in data and b"tEXt" not in data
    video.write_png(path, np.zeros((4, 6, 3), np.uint8))
    assert path.read_bytes() == data
    assert sorted(os.listdir(tmp_path)) == ["frame.png"]


def test_png_is_lossless(tmp_path):
    import imageio.v3 as iio

    image = np.random.default_rng(3).integers(0, 256, size=(17, 23, 3), dtype=np.uint8)
    video.write_png(tmp_path / "noise.png", image)
    np.testing.assert_array_equal(iio.imread(tmp_path / "noise.png"), image)


def test_inward_winding_is_turned_outwards(gl, body):
    faces, v = body
    images = []
    for triangles in (faces, faces[:, ::-1]):
        for camera in ("follow", "fixed"):
            with render.Renderer(triangles, len(v), ["LBS"], size=SIZE, camera=camera) as r:
                if camera == "fixed":
                    r.fit_fixed(v.min(axis=0), v.max(axis=0))
                images.append(r.render_frame([v], 0, 0.0))
    np.testing.assert_array_equal(images[0], images[2])
    np.testing.assert_array_equal(images[1], images[3])


def test_sizes_are_made_even(gl, body):
    faces, v = body
    with render.Renderer(faces, len(v), ["A", "B"], size=(161, 121)) as r:
        image = r.render_frame([v, v], 0, 0.0)
    assert (r.width, r.height) == (162, 122)
    assert image.shape == (122, 324, 3)


def test_diff_panel_colours_where_the_positions_differ(gl, body):
    faces, v = body
    moved = v.copy()
    right = v[:, 0] > 0.15                                # the character's left arm: screen right, front view
    moved[right, 2] += 0.05                               # 50 mm towards the camera
    with render.Renderer(faces, len(v), ["LBS", "DQBS"], size=SIZE, diff=True, camera="fixed",
                         diff_max_mm=100.0) as r:
        r.fit_fixed(v.min(axis=0) - 0.05, v.max(axis=0) + 0.05)
        same = r.render_frame([v, v], 0, 0.0)
        differ = r.render_frame([v, moved], 1, 1 / 30)
    W, H = r.width, r.height
    # the diff panel draws the first panel's positions (unchanged here): only colours change
    a, b = _panel(same, 2, W).astype(int), _panel(differ, 2, W).astype(int)
    changed = np.abs(a - b).sum(axis=2) > 30
    body_mask = np.any(_panel(same, 0, W) != _panel(same, 2, W), axis=2)  # skin vs. colour-mapped: the body
    screen_x = np.arange(W)[None, :].repeat(H, axis=0)
    centre = W // 2
    body_left, body_right = body_mask & (screen_x < centre - W // 10), body_mask & (screen_x > centre + W // 10)
    bar = screen_x > W - W // 4                             # the colour bar and its labels
    assert changed[body_right & ~bar].mean() > 0.5
    assert changed[body_left].mean() < 0.02
    # the bar, at the right, runs from the colormap's bottom (0 mm) to its top (100 mm); the
    # body's largest distance (50 mm) stays below the top colour
    lut = render._colormap_lut("viridis")
    strip = _panel(differ, 2, W)[:, W - W // 4:].astype(int)
    top_colour, bottom_colour = (lut[-1] * 255).round(), (lut[0] * 255).round()
    assert (np.abs(strip[:H // 2] - top_colour).sum(axis=2) <= 3).any()
    assert (np.abs(strip[H // 2:] - bottom_colour).sum(axis=2) <= 3).any()
    assert not (np.abs(_panel(differ, 2, W)[:, :W - W // 4] - top_colour).sum(axis=2) <= 3).any()


def test_skeleton_overlay_draws_the_bones(gl, body):
    faces, v = body
    joints = np.array([[0.0, -0.1, 0.0], [0.0, 0.4, 0.0], [0.4, 0.4, 0.0]])
    with render.Renderer(faces, len(v), ["LBS"], size=SIZE, skeleton_overlay=True) as r:
        plain = r.render_frame([v], 0, 0.0)
        drawn = r.render_frame([v], 0, 0.0, joints=joints, parents=[-1, 0, 1])
    red = np.all(drawn == render.SKELETON_COLOR, axis=2)
    assert red.sum() > 100 and not np.all(plain == render.SKELETON_COLOR, axis=2).any()


def test_views_and_close_up_frame_differently(gl, body):
    faces, v = body
    images = {}
    for view in render.VIEWS:
        with render.Renderer(faces, len(v), ["LBS"], size=SIZE, view=view) as r:
            images[view] = r.render_frame([v], 0, 0.0)
    for a in render.VIEWS:
        for b in render.VIEWS:
            if a < b:
                assert np.any(images[a] != images[b]), (a, b)
    head = v[np.argmax(v[:, 1])]
    with render.Renderer(faces, len(v), ["LBS"], size=SIZE, focus_points=[head - [0, 0.1, 0]]) as r:
        close = r.render_frame([v], 0, 0.0)
    assert np.any(close != images["front"])
    with pytest.raises(MocapskinError, match="unknown view"):
        render.view_rotation("back")


# --- the camera (numpy only) ---------------------------------------------------------------


def _camera(mode: str):
    rotation = render.view_rotation("front")
    return render._Camera(mode, rotation, 4 / 3, np.radians(render.YFOV_DEG), follow_seconds=0.3, zoom_seconds=1.0)


def test_follow_camera_is_smooth_and_fixed_camera_does_not_move():
    rng = np.random.default_rng(7)
    half = np.array([0.4, 0.9, 0.2])
    follow, fixed = _camera("follow"), _camera("fixed")
    fixed.fit(np.array([-3.0, -1.0, -1.0]), np.array([3.0, 1.0, 1.0]))
    poses, fixed_poses, targets = [], [], []
    for f in range(240):                                   # 2 s at 120 fps: a walk along x, with jitter
        t = f / 120
        target = np.array([1.4 * t, 0.0, 0.0]) + rng.normal(scale=0.02, size=3)
        targets.append(target)
        poses.append(follow.update(target - half, target + half, target, t))
        fixed_poses.append(fixed.update(target - half, target + half, target, t))
    positions = np.array([p[:3, 3] for p in poses])
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    target_steps = np.linalg.norm(np.diff(np.array(targets), axis=0), axis=1)
    assert steps[60:].std() < 0.2 * target_steps[60:].std()            # the jitter is filtered out
    assert abs(positions[-1, 0] - targets[-1][0]) < 0.6                 # and the walk is followed
    assert all(np.array_equal(p, fixed_poses[0]) for p in fixed_poses)
    # the box stays in view: it projects inside the picture every frame
    for pose, target in zip(poses, targets):
        corners = render.box_corners(target - half, target + half)
        pixels = render.project(corners, pose, np.radians(render.YFOV_DEG), 640, 480)
        assert np.all((pixels >= 0) & (pixels <= [640, 480]))


def test_smooth_normals_of_a_box_point_outwards():
    v = render.box_corners(np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0]))
    # trimesh's box winding, outward
    import trimesh

    box = trimesh.creation.box(extents=(2, 2, 2))
    order = [int(np.argmin(np.linalg.norm(v - p, axis=1))) for p in box.vertices]
    faces = np.array(order)[box.faces]
    normals = render.smooth_normals(v, faces)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, rtol=1e-6)
    assert np.all(np.einsum("ij,ij->i", normals, v) > 0)


# --- video files ---------------------------------------------------------------------------


def test_mp4_decodes_to_every_frame_at_an_even_size(gl, body, tmp_path):
    pytest.importorskip("imageio_ffmpeg")
    import imageio.v2 as imageio

    faces, v = body
    path = tmp_path / "out" / "walk.mp4"
    with render.Renderer(faces, len(v), ["LBS", "DQBS"], size=(160, 120)) as r:
        with video.VideoWriter(path, fps=24) as writer:
            for f in range(5):
                writer.append(r.render_frame([v, _swayed(v, 0.02 * f)], f, f / 24))
    reader = imageio.get_reader(path, format="FFMPEG")
    frames = [frame for frame in reader]
    reader.close()
    assert len(frames) == 5
    assert frames[0].shape == (120, 320, 3)
    assert sorted(os.listdir(path.parent)) == ["walk.mp4"]
    # an odd-sized picture is padded to even, not resized
    odd = tmp_path / "odd.mp4"
    with video.VideoWriter(odd, fps=10) as writer:
        for f in range(3):
            writer.append(np.full((33, 45, 3), 40 * f, dtype=np.uint8))
    reader = imageio.get_reader(odd, format="FFMPEG")
    frames = [frame for frame in reader]
    reader.close()
    assert len(frames) == 3 and frames[0].shape == (34, 46, 3)


def test_gif_round_trip_and_nothing_left_on_error(tmp_path):
    import imageio.v3 as iio

    images = [np.full((20, 30, 3), (60 * k, 100, 200 - 60 * k), dtype=np.uint8) for k in range(3)]
    with video.VideoWriter(tmp_path / "a.gif", fps=10) as writer:
        for image in images:
            writer.append(image)
    frames = iio.imread(tmp_path / "a.gif", index=None)
    assert frames.shape[:3] == (3, 20, 30)
    np.testing.assert_allclose(frames[1][..., :3].astype(int), images[1].astype(int), atol=4)

    for name in ("b.gif", "b.mp4"):
        with pytest.raises(RuntimeError):
            with video.VideoWriter(tmp_path / name, fps=10) as writer:
                writer.append(images[0])
                raise RuntimeError("interrupted")
    assert sorted(os.listdir(tmp_path)) == ["a.gif"]
    with pytest.raises(MocapskinError, match="unknown video format"):
        video.VideoWriter(tmp_path / "c.avi", fps=10)
    with pytest.raises(MocapskinError, match="frame 1 is 31x20"):
        with video.VideoWriter(tmp_path / "d.gif", fps=10) as writer:
            writer.append(images[0])
            writer.append(np.zeros((20, 31, 3), np.uint8))
    assert sorted(os.listdir(tmp_path)) == ["a.gif"]


def test_bad_input_is_a_mocapskin_error(gl, body):
    faces, v = body
    with render.Renderer(faces, len(v), ["LBS", "DQBS"], size=SIZE) as r:
        with pytest.raises(MocapskinError, match="expected 2 panels"):
            r.render_frame([v], 0, 0.0)
        with pytest.raises(MocapskinError, match="NaN"):
            r.render_frame([v, np.full_like(v, np.nan)], 0, 0.0)
    with pytest.raises(MocapskinError, match="closed"):
        r.render_frame([v, v], 0, 0.0)
    with pytest.raises(MocapskinError, match="two panels"):
        render.Renderer(faces, len(v), ["LBS"], diff=True)
    with pytest.raises(MocapskinError, match="faces use vertices"):
        render.Renderer(faces, 10, ["LBS"])
