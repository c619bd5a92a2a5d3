"""The bundled samples are the project's own: regenerating them gives the committed bytes."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from skinning.asfamc import load_amc, load_asf

from conftest import SAMPLES


def test_samples_regenerate_identically(tmp_path):
    subprocess.run([sys.executable, str(SAMPLES / "make_samples.py"), str(tmp_path)], check=True,
                   capture_output=True)
    for name in ("sample.asf", "walk.amc", "stress.amc", "demo.amc"):
        assert (tmp_path / name).read_bytes() == (SAMPLES / name).read_bytes(), name


def test_sample_skeleton_is_cmu_style_and_stress_reaches_its_angles():
    sk = load_asf(SAMPLES / "sample.asf")
    assert sk.n_joints == 31 and len(sk.root_order) + sum(map(len, sk.dofs[1:])) == 62
    walk = load_amc(SAMPLES / "walk.amc", sk)
    stress = load_amc(SAMPLES / "stress.amc", sk)
    assert walk.n_frames == 360 and stress.n_frames == 480

    def peak(motion, bone, dof):
        j = sk.index(bone)
        return np.degrees(np.abs(motion.angles[:, j, sk.dofs[j].index(dof)])).max()

    for side in "lr":
        assert abs(peak(stress, side + "radius", "rx") - 150) < 0.01
        assert abs(peak(stress, side + "tibia", "rx") - 150) < 0.01
        assert abs(peak(stress, side + "wrist", "ry") - 170) < 0.01
    # The walk moves forward along +Z at about 1.2 m/s.
    speed = (walk.root_translation[-1, 2] - walk.root_translation[0, 2]) / (walk.n_frames - 1) * walk.fps
    assert 1.1 < speed < 1.3
