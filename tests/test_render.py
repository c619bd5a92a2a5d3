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

    assert render.platform._version(OpenGL.__version__) >= render.MIN_PYOPENGL, (
        f"PyOpenGL {OpenGL.__version__} < 3.1.5: pyrender's pin came back; run make setup")
    assert hasattr(osmesa, "OSMesaCreateContextAttribs")


def test_old_pyopengl_is_refused_with_the_fix(monkeypatch):
    assert render.platform._version("3.1.10") > render.platform._version("3.1.5")       # not a string comparison
    assert render.platform._version("3.1.5") == (3, 1, 5)
    assert render.platform._version("3.1.7rc1") == (3, 1, 7)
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

    monkeypatch.setattr(render.platform, "_new_offscreen", broken)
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
    lut = render.renderer._colormap_lut("viridis")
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
    return render.camera._Camera(mode, rotation, 4 / 3, np.radians(render.YFOV_DEG), follow_seconds=0.3,
                                 zoom_seconds=1.0)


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


def test_gif_frames_stream_to_disk_and_read_back_exactly(tmp_path):
    """Each frame's image block is on disk as it is appended (the file grows frame by frame,
    nothing is held), and Pillow and ffmpeg read back every frame as its quantised image, the
    delays in whole centiseconds and an endless loop."""
    import subprocess

    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    from PIL import Image, ImageSequence

    rng = np.random.default_rng(3)
    images = [rng.integers(0, 256, (37, 53, 3), dtype=np.uint8) for _ in range(6)]
    images.append(np.zeros((37, 53, 3), np.uint8))                   # one colour only
    images.append(np.repeat(np.linspace(0, 255, 53, dtype=np.uint8)[None, :, None], 37, 0).repeat(3, 2))
    images.append(images[-1].copy())                                 # no change: a one-pixel block
    images.append(images[-1].copy())
    images[-1][5:9, 40:50] = (250, 10, 10)                           # a patch changes: a box
    path = tmp_path / "s.gif"
    sizes = []
    with video.VideoWriter(path, fps=40) as writer:
        for image in images:
            writer.append(image)
            (part,) = [p for p in tmp_path.iterdir() if p.name.endswith(".part")]
            sizes.append(part.stat().st_size)
    assert all(b > a for a, b in zip(sizes, sizes[1:])) and sorted(os.listdir(tmp_path)) == ["s.gif"]
    expected = [np.asarray(Image.fromarray(i, "RGB").quantize(256).convert("RGB")) for i in images]
    with Image.open(path) as gif:
        assert gif.n_frames == len(images) and gif.info.get("loop") == 0
        read = [(f.info["duration"], np.asarray(f.convert("RGB"))) for f in ImageSequence.Iterator(gif)]
        boxes = []
        for k in (0, 8, 9):
            gif.seek(k)
            boxes.append(gif.tile[0][1])                             # the block's extent in the file
    assert boxes == [(0, 0, 53, 37), (0, 0, 1, 1), (40, 5, 50, 9)]
    # 40 fps is 2.5 cs a frame: the running ends 2, 5, 8, 10 ... cs (halves to even) sum to 8 / 40 s
    assert [d for d, _ in read] == [20, 30, 30, 20, 20, 30, 30, 20, 20, 30]
    for (_, frame), want in zip(read, expected):
        np.testing.assert_array_equal(frame, want)
    ffmpeg = [imageio_ffmpeg.get_ffmpeg_exe(), "-v", "error", "-i", str(path), "-fps_mode", "passthrough",
              "-f", "rawvideo", "-pix_fmt", "rgb24", "-"]            # a second decoder: ffmpeg's
    raw = subprocess.run(ffmpeg, capture_output=True, check=True).stdout
    decoded = np.frombuffer(raw, np.uint8).reshape(-1, 37, 53, 3)
    assert len(decoded) == len(images)
    for frame, want in zip(decoded, expected):
        np.testing.assert_array_equal(frame[..., :3], want)
    with pytest.raises(MocapskinError, match="at least 0.001526 fps"):
        video.VideoWriter(tmp_path / "slow.gif", fps=0.001)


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


# --- the render sink, driven by skinning.sinks.run -----------------------------------------

METHODS = ("lbs", "dqbs")


@pytest.fixture(scope="module")
def bound():
    """(skeleton, stress motion, binding) of the bundled samples."""
    from skinning.asfamc import load_amc, load_asf
    from skinning.bind import bind
    from skinning.exchange.meshes import load_mesh

    skeleton = load_asf(SAMPLES / "sample.asf")
    motion = load_amc(SAMPLES / "stress.amc", skeleton)
    return skeleton, motion, bind(skeleton, load_mesh(SAMPLES / "body.obj"))


def _context(bound, rows):
    from skinning import sinks

    skeleton, motion, binding = bound
    motion = motion.select(np.asarray(rows))
    job = sinks.Job("stress", METHODS, motion.frame_numbers, motion.fps)
    return sinks.Context(job, binding.rig(skeleton), motion, binding)


def _run(context, path, chunk_frames=4, progress=None, **options):
    """check, plan and run one RenderSink; returns (sink, summary)."""
    from skinning import sinks

    sink = render.RenderSink(path, **{"size": (64, 48), **options})
    sink.check()
    sinks.plan([sink], context.job)
    (summary,) = sinks.run([sink], context, chunk_frames=chunk_frames, progress=progress)
    return sink, summary


def _files(directory) -> dict:
    return {p.name: p.read_bytes() for p in sorted(directory.iterdir())}


#: options and the first of 24 frames of the stress clip (300: the forearm twist; 40: the elbow
#: bends, the wrist moves 15 cm)
RESUME_CASES = {
    "follow-every-diff": ({"camera": "follow", "every": 2, "diff": True}, 300),
    "follow-focus-skeleton": ({"camera": "follow", "focus": "lwrist", "skeleton": True}, 40),
    "fixed-diff": ({"camera": "fixed", "diff": True}, 300),
    "fixed-focus": ({"camera": "fixed", "focus": "lwrist", "every": 2}, 40),
}


@pytest.mark.parametrize("case", list(RESUME_CASES))
def test_resumed_png_render_is_byte_identical(gl, bound, tmp_path, case):
    """An interrupted run (Ctrl-C after 8 frames of the pass), resumed, and a run with holes (frames
    deleted), resumed, give the bytes of an uninterrupted run; only missing frames are drawn."""
    options, first = RESUME_CASES[case]
    context = _context(bound, np.arange(first, first + 24))
    _, summary = _run(context, tmp_path / "full", **options)
    full = _files(tmp_path / "full")
    assert summary.frames == len(full) == len(range(0, 24, options.get("every", 1)))

    calls = []

    def interrupt(n):
        calls.append(n)
        if sum(calls) >= 8:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        _run(context, tmp_path / "cut", progress=interrupt, **options)
    partial = _files(tmp_path / "cut")
    assert 0 < len(partial) < len(full) and all(full[name] == data for name, data in partial.items())
    _, summary = _run(context, tmp_path / "cut", resume=True, **options)
    assert _files(tmp_path / "cut") == full
    assert (summary.frames, summary.skipped) == (len(full) - len(partial), len(partial))

    names = sorted(full)
    for name in (names[0], names[len(names) // 2], names[-2]):
        (tmp_path / "full" / name).unlink()
    _, summary = _run(context, tmp_path / "full", resume=True, **options)
    assert _files(tmp_path / "full") == full
    assert summary.frames == 3 and summary.files == 3


def test_every_nth_frame_matches_the_same_frame_of_a_full_render(gl, bound, tmp_path):
    """The follow camera is advanced through the frames --every skips: frame k looks the same
    whether its neighbours are drawn or not."""
    context = _context(bound, np.arange(100, 120))
    _run(context, tmp_path / "all")
    _, summary = _run(context, tmp_path / "third", every=3)
    third, every = _files(tmp_path / "third"), _files(tmp_path / "all")
    assert summary.frames == len(third) == 7
    assert all(every[name] == data for name, data in third.items())


def test_diff_scale_is_one_per_render_from_the_prepass(gl, bound, tmp_path):
    from skinning import stream

    skeleton, motion, binding = bound
    context = _context(bound, np.arange(290, 340, 5))           # the distance grows with the twist
    sink, _ = _run(context, tmp_path / "auto", diff=True, size=(96, 72))
    largest = 0.0
    for chunk in stream.frames(context.skeleton, context.motion, binding, METHODS):
        largest = max(largest, float(np.linalg.norm(chunk.points["dqbs"] - chunk.points["lbs"], axis=2).max()))
    unit_to_mm = 1000.0 * skeleton.metres_per_unit / binding.scale
    top = render.nice_ceiling(largest * unit_to_mm)
    assert top > 5 and sink.renderer.diff_max_mm == top
    # the first frame (nearly no difference) is drawn on the clip's scale, not its own
    first = context.motion.select([0])
    single = type(context)(context.job.__class__("stress", METHODS, first.frame_numbers, first.fps),
                           context.skeleton, first, binding)
    _run(single, tmp_path / "given", diff=True, size=(96, 72), diff_max=top)
    _run(single, tmp_path / "own", diff=True, size=(96, 72))
    name = "frame_00291.png"
    assert (tmp_path / "auto" / name).read_bytes() == (tmp_path / "given" / name).read_bytes()
    assert (tmp_path / "auto" / name).read_bytes() != (tmp_path / "own" / name).read_bytes()


@pytest.mark.parametrize("top", [1.0, 2.5, 25.0, 250.0, 0.25])
def test_colour_bar_labels_lie_inside_the_panel(top):
    from PIL import Image, ImageDraw

    from skinning.render.renderer import _font, colour_bar_layout

    for width, height in ((320, 240), (160, 120), (640, 480)):
        font, pad = _font(max(10, round(height / 34))), max(3, height // 120)
        draw = ImageDraw.Draw(Image.new("RGB", (width, height)))
        (left, bar_top, right, bottom), ticks = colour_bar_layout(draw, top, font, pad, width, height)
        assert 0 < left < right < width and 0 < bar_top < bottom < height
        for _, text, (x, y) in ticks:
            x0, y0, x1, y1 = draw.textbbox((x, y), text, font=font)
            assert right < x0 and x1 <= width - pad and 0 <= y0 and y1 <= height, (text, width)


def test_colour_bar_label_is_not_clipped_in_pixels(gl, body):
    faces, v = body
    moved = _swayed(v, 0.02)
    with render.Renderer(faces, len(v), ["LBS", "DQBS"], size=SIZE, diff=True, diff_max_mm=25.0) as r:
        image = r.render_frame([v, moved], 0, 0.0)
    W, pad = r.width, max(3, r.height // 120)
    margin = _panel(image, 2, W)[:, W - pad:].astype(int)     # "12.5 mm" used to run into it
    assert not (margin.sum(axis=2) < 300).any()


def test_frame_label_shows_the_clip_time_also_for_a_single_frame(gl, bound, tmp_path):
    from skinning import stream
    from skinning.exchange.video import png_bytes
    from skinning.geometry import triangulate

    context = _context(bound, [60])                             # frame 61: 0.5 s into the clip
    _run(context, tmp_path, size=(96, 72))
    binding = bound[2]
    (chunk,) = stream.frames(context.skeleton, context.motion, binding, METHODS)
    faces = triangulate(binding.mesh.face_offsets, binding.mesh.face_vertices)
    expected = {}
    for time_s in (0.5, 0.0):
        with render.Renderer(faces, binding.mesh.n_vertices, ["LBS", "DQBS"], size=(96, 72), up=binding.up,
                             facing=binding.facing) as r:
            expected[time_s] = png_bytes(r.render_frame([chunk.points[m][0] for m in METHODS], 61, time_s))
    written = (tmp_path / "frame_00061.png").read_bytes()
    assert written == expected[0.5] != expected[0.0]


def test_the_view_does_not_turn_with_the_character(gl, body):
    faces, v = body
    turn = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])      # 90 degrees about up
    with render.Renderer(faces, len(v), ["LBS"], size=SIZE, view="side") as r:
        poses = [r.advance([v @ turn.T if k % 2 else v], k, k / 30) for k in range(4)]
    for pose in poses:
        np.testing.assert_array_equal(pose[:3, :3], render.view_rotation("side"))


def test_existing_outputs_and_bad_options_are_one_line_errors(gl, bound, tmp_path):
    context = _context(bound, np.arange(0, 6))
    _run(context, tmp_path / "png")
    with pytest.raises(MocapskinError, match="already exist.*--force.*--resume") as caught:
        _run(context, tmp_path / "png")
    assert "\n" not in str(caught.value)
    _, summary = _run(context, tmp_path / "png", resume=True)
    assert (summary.frames, summary.skipped, summary.files) == (0, 6, 0)
    _, summary = _run(context, tmp_path / "png", force=True)
    assert (summary.frames, summary.skipped, summary.files) == (6, 0, 6)

    gif = tmp_path / "a.gif"
    _run(context, gif)
    with pytest.raises(MocapskinError, match="already exists"):
        render.RenderSink(gif).check()
    _, summary = _run(context, gif, resume=True)
    assert (summary.frames, summary.skipped) == (0, 1)

    for options, message in (({"every": 0}, "--every"), ({"view": "back"}, "unknown view"),
                             ({"path": tmp_path / "x.avi"}, r"\.avi"), ({"size": (8, 8)}, "16x16"),
                             ({"diff_max": -1.0}, "--diff-max"), ({"path": tmp_path / "png" / "frame_00001.png"},
                                                                   r"\.png")):
        options = {"path": tmp_path / "new", **options}
        with pytest.raises(MocapskinError, match=message):
            render.RenderSink(**options).check()
    with pytest.raises(MocapskinError, match="unknown joint"):
        _run(context, tmp_path / "focus", focus="nosuchjoint")
    with pytest.raises(MocapskinError, match="unknown joint"):
        _run(context, tmp_path / "focus.mp4", focus="nosuchjoint")
    assert not (tmp_path / "focus.mp4").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_a_gif_faster_than_gif_allows_is_warned_about_with_the_every_that_fits(tmp_path):
    from skinning import sinks

    job = sinks.Job("stress", METHODS, np.arange(1, 13), 120.0)
    for every, fps, hint in ((1, None, "every 3rd frame (--every 3)"), (2, None, "--every 3"), (3, None, None),
                             (1, 60.0, "--fps 50")):
        sink = render.RenderSink(tmp_path / "a.gif", every=every, fps=fps)
        sink.plan(job)
        warnings = sink.close().warnings
        assert (hint is None) == (not warnings) and (hint is None or hint in warnings[0]), (every, fps, warnings)
    # One rendered frame has no rate to play at: no warning (it advised --every 72 for --every 30).
    for numbers, every in ((np.arange(100, 130), 30), (np.array([105]), 1)):
        sink = render.RenderSink(tmp_path / "one.gif", every=every)
        sink.plan(sinks.Job("stress", METHODS, numbers, 120.0))
        assert sink.close().warnings == ()


def test_mp4_from_the_sink_has_every_rendered_frame(gl, bound, tmp_path, capfd):
    import imageio.v3 as iio

    context = _context(bound, np.arange(0, 20))
    path = tmp_path / "out" / "clip.mp4"
    _, summary = _run(context, path, every=2, size=(63, 47))
    frames = list(iio.imiter(path))
    assert len(frames) == summary.frames == 10 and frames[0].shape == (48, 128, 3)
    assert sorted(os.listdir(path.parent)) == ["clip.mp4"]
    captured = capfd.readouterr()
    assert captured.err == "" and captured.out == ""              # ffmpeg's stderr is not leaked


def test_ffmpeg_that_dies_is_one_line_and_leaves_nothing(tmp_path):
    pytest.importorskip("imageio_ffmpeg")
    path = tmp_path / "x.mp4"
    writer = video.VideoWriter(path, fps=10, size=(32, 32))
    writer.append(np.zeros((32, 32, 3), np.uint8))
    writer._format.process.kill()
    writer._format.process.wait()
    with pytest.raises(MocapskinError, match=r"x\.mp4: cannot write: ffmpeg stopped \(killed by signal 9\)"):
        for _ in range(50):                                      # the pipe's buffer may take a few
            writer.append(np.zeros((32, 32, 3), np.uint8))
    writer.abort()
    assert os.listdir(tmp_path) == []


def test_ffmpeg_dies_with_the_tool_and_its_temporary_is_swept(tmp_path):
    pytest.importorskip("imageio_ffmpeg")
    import contextlib
    import signal
    import time

    from skinning.exchange.atomic import sweep_stale

    path = tmp_path / "clip.mp4"
    # A process that also holds ffmpeg's stdin (as a forked worker would) keeps the pipe open
    # after the tool dies: ffmpeg sees no end of input, only the parent-death signal ends it.
    child = subprocess.Popen([sys.executable, "-c", f"""
import subprocess, sys, time
import numpy as np
from skinning.exchange.video import VideoWriter
writer = VideoWriter({str(path)!r}, fps=10, size=(32, 32))
writer.append(np.zeros((32, 32, 3), np.uint8))
keeper = subprocess.Popen(["sleep", "60"], pass_fds=[writer._format.process.stdin.fileno()])
print(writer._format.process.pid, keeper.pid, flush=True)
time.sleep(60)
"""], stdout=subprocess.PIPE, text=True, cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    try:
        ffmpeg, keeper = (int(pid) for pid in child.stdout.readline().split())
    finally:
        child.send_signal(signal.SIGKILL)                        # no cleanup code runs
        child.wait()

    def gone(pid):
        try:
            with open(f"/proc/{pid}/stat") as stat:
                return stat.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")
        except FileNotFoundError:
            return True

    deadline = time.monotonic() + 10
    while not gone(ffmpeg) and time.monotonic() < deadline:
        time.sleep(0.05)
    died = gone(ffmpeg)
    for pid in (keeper,) if died else (keeper, ffmpeg):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    if sys.platform.startswith("linux"):
        assert died, "ffmpeg outlived the process that started it"
    deadline = time.monotonic() + 10
    while not gone(ffmpeg) and time.monotonic() < deadline:
        time.sleep(0.05)
    stale = [p for p in os.listdir(tmp_path) if p.startswith(".clip.mp4.")]
    assert len(stale) == 1 and f".{child.pid}." in stale[0]
    live = video.VideoWriter(path, fps=10, size=(32, 32))         # this process's: kept
    assert sweep_stale([str(path)]) == 1
    assert [p for p in os.listdir(tmp_path)] == [os.path.basename(live._format.tmp)]
    live.abort()
    assert os.listdir(tmp_path) == []


def test_a_forced_render_sweeps_stale_mp4_temporaries_only(gl, bound, tmp_path):
    context = _context(bound, np.arange(0, 4))
    path = tmp_path / "clip.mp4"
    _run(context, path)
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = tmp_path / f".clip.mp4.{int(dead.stdout)}.0123456789ab.part.mp4"
    alive = tmp_path / f".clip.mp4.{os.getppid()}.0123456789ab.part.mp4"
    stale.write_bytes(b"partial")
    alive.write_bytes(b"someone else's, in flight")
    _run(context, path, force=True)
    assert sorted(os.listdir(tmp_path)) == sorted([alive.name, "clip.mp4"])


@pytest.mark.parametrize("kind", ["png", "mp4"])
def test_memory_is_flat_in_the_clip_length(gl, bound, tmp_path, kind):
    """Forty frames more hold less than twenty frames' pictures more (a 2-panel 160x120 frame is
    115 kB; the peak varies by about 800 kB from run to run with the threads' timing)."""
    import tracemalloc

    peaks = []
    for n in (8, 8, 48):                                         # the first: one-time allocations
        context = _context(bound, np.arange(0, n))
        out = tmp_path / f"{len(peaks)}{'.mp4' if kind == 'mp4' else ''}"
        tracemalloc.start()
        try:
            _run(context, out, size=(160, 120), chunk_frames=2)
            peaks.append(tracemalloc.get_traced_memory()[1])
        finally:
            tracemalloc.stop()
    print(f"{kind}: traced peaks {peaks}")
    assert peaks[2] - peaks[1] < 20 * 160 * 120 * 2 * 3
