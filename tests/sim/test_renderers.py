"""Both renderers draw the same world (issue 21: EGL once drew no tissue, silently).

The bounds below come from measurements on PyBullet 3.2.7's EGL plug-in on Mesa's
llvmpipe against TinyRenderer, over 18 states (6 seeded resets, 2 steps each)
per scenario at 128 and 512 px:

* EGL shades with its own fixed OpenGL shader, which never brightens a surface
  beyond its texture colour, while the scene's TinyRenderer lighting (ambient
  0.55, diffuse 0.5, specular 0.15) does: EGL frames are 11-16 % darker (mean
  ratio EGL/TinyRenderer 0.84-0.89 per channel). On the red tissue that is a
  mean absolute difference of at most 35.5 in R and 8.9 in G and B.
* Geometry and textures agree: at most 0.7 % of the pixels differ by more than
  64 in some channel (edges of the instrument, rasterised differently), and
  the marker's moment ellipse differs by at most 0.98 px in centre and 5 % in
  major axis.

The former defect (the tissue left out, a lavender background), over the same
states, measured a mean absolute difference of 46-48 / 132-135 / 161-165
(R / G / B), 96-98 % of the pixels differing by more than 64, and EGL's mean G
and B 3-6 times TinyRenderer's: these tests fail on it (checked against commit
d62c290).
"""

import functools
import importlib.util

import numpy as np
import pybullet as p
import pytest

import lapctl.sim.scene as scene_module
from lapctl.camera import CameraIntrinsics
from lapctl.errors import SimulationError
from lapctl.kinematics.arm import LaparoscopeArm
from lapctl.sim.envs import LapRecoverEnv
from lapctl.sim.scene import LaparoscopeScene, _egl_failure
from lapctl.vision import fit_ellipse_moments

#: The flat-patch scenarios (scenario D's cavity: tests/sim/test_scenario_d.py).
SCENARIOS = ("A", "B", "C")
#: Mean absolute difference per channel (R, G, B) of an EGL and a TinyRenderer frame.
MAX_MEAN_ABS_DIFF = np.array([40.0, 12.0, 12.0])
#: A pixel "differs" when some channel differs by more than this (shading stays below).
DIFFERENT_PIXEL = 64
MAX_DIFFERENT_FRACTION = 0.02
MAX_MARKER_CENTRE_PX = 1.5
MAX_MARKER_MAJOR_RATIO = 0.08
#: EGL's mean brightness over TinyRenderer's, per channel (the shading difference the
#: docs describe).
DARKER = (0.78, 0.93)


@functools.cache
def _states(scenario, n_resets=2, n_steps=1):
    """(q, world_T_instrument, texture seed, tissue xy, yaw) of seeded env states."""
    env = LapRecoverEnv(scenario=scenario)
    rng = np.random.default_rng(21)
    out = []
    try:
        for seed in range(n_resets):
            _, info = env.reset(seed=seed)
            for k in range(n_steps + 1):
                if k:
                    _, _, _, _, info = env.step(int(rng.integers(6)))
                out.append(
                    (
                        info["q"],
                        info["world_T_instrument"],
                        int(rng.integers(8)),
                        rng.uniform(-0.03, 0.03, 2),
                        float(rng.uniform(0, 2 * np.pi)),
                    )
                )
    finally:
        env.close()
    return out


def _render(scene, state, cam):
    q, T_instrument, texture_seed, xy, yaw = state
    scene.set_q(q)
    scene.set_instrument_pose(T_instrument)
    scene.set_texture_seed(texture_seed)
    scene.set_tissue_offset(xy, yaw)
    return scene.render(scene.arm.camera_pose(q), cam)


@pytest.fixture(scope="module")
def arm():
    return LaparoscopeArm()


@pytest.fixture(scope="module")
def egl_available(arm):
    try:
        LaparoscopeScene(arm, "A", renderer="egl").close()
    except SimulationError as exc:
        pytest.skip(f"the EGL plug-in cannot load here: {exc}")


def _in_code_tissue(self):
    """The tissue as the scene built it before it came from a file (vertex arrays)."""
    h = 0.15
    vis = p.createVisualShape(
        p.GEOM_MESH,
        vertices=[[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]],
        indices=[0, 1, 2, 0, 2, 3],
        uvs=[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]],
        normals=[[0.0, 0.0, 1.0]] * 4,
        physicsClientId=self._client,
    )
    return int(
        p.createMultiBody(baseMass=0, baseVisualShapeIndex=vis, physicsClientId=self._client)
    )


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_the_tissue_file_gives_tinyrenderer_the_same_frames_bit_for_bit(scenario, arm, monkeypatch):
    """The recorded results were rendered from the in-code mesh; nothing of them may move."""
    states = _states(scenario)
    cams = [CameraIntrinsics(128, 128), CameraIntrinsics(512, 512)]
    frames = {}
    for source in ("file", "in code"):
        if source == "in code":
            monkeypatch.setattr(LaparoscopeScene, "_make_tissue", _in_code_tissue)
        scene = LaparoscopeScene(arm, scenario)
        try:
            frames[source] = [_render(scene, s, cam) for s in states for cam in cams]
        finally:
            scene.close()
    for (rgb_file, mask_file), (rgb_code, mask_code) in zip(
        frames["file"], frames["in code"], strict=True
    ):
        assert np.array_equal(rgb_file, rgb_code)
        assert np.array_equal(mask_file, mask_code)


@pytest.mark.parametrize("size", [128, 512])
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_egl_draws_the_world_tinyrenderer_draws(scenario, size, arm, egl_available):
    states = _states(scenario)
    cam = CameraIntrinsics(size, size)
    scenes = {r: LaparoscopeScene(arm, scenario, renderer=r) for r in ("tiny", "egl")}
    try:
        for state in states:
            (tiny, tiny_mask), (egl, egl_mask) = (_render(scenes[r], state, cam) for r in scenes)
            diff = np.abs(tiny.astype(int) - egl.astype(int))
            mean_abs = diff.reshape(-1, 3).mean(axis=0)
            different = (diff.max(axis=-1) > DIFFERENT_PIXEL).mean()
            assert np.all(mean_abs <= MAX_MEAN_ABS_DIFF), mean_abs
            assert different <= MAX_DIFFERENT_FRACTION, different
            ratio = egl.reshape(-1, 3).mean(axis=0) / tiny.reshape(-1, 3).mean(axis=0)
            assert np.all((ratio > DARKER[0]) & (ratio < DARKER[1])), ratio
            if scenario == "C":  # no marker: in neither mask (EGL's segmentation drew it)
                assert not tiny_mask.any() and not egl_mask.any()
                continue
            a = fit_ellipse_moments(tiny_mask.astype(float))
            b = fit_ellipse_moments(egl_mask.astype(float))
            assert a is not None and b is not None
            assert np.hypot(*np.subtract(a.center, b.center)) <= MAX_MARKER_CENTRE_PX
            assert abs(b.major / a.major - 1.0) <= MAX_MARKER_MAJOR_RATIO
    finally:
        for scene in scenes.values():
            scene.close()


def test_an_egl_env_runs_the_same_episode(egl_available):
    """Same seed, same joint path; the features differ by the rasterisation only."""
    envs = [LapRecoverEnv(scenario="B", renderer=r) for r in ("tiny", "egl")]
    try:
        (obs_t, info_t), (obs_e, info_e) = (env.reset(seed=3) for env in envs)
        for action in (0, 2, 4):
            assert np.array_equal(info_t["q"], info_e["q"])
            # measured at most 0.011 (0.7 px at 128 px) over 16 states per scenario
            assert np.abs(info_t["features"] - info_e["features"]).max() < 0.03
            diff = np.abs(obs_t.astype(int) - obs_e.astype(int))
            assert np.all(diff.reshape(-1, 3).mean(axis=0) <= MAX_MEAN_ABS_DIFF)
            (obs_t, _, _, _, info_t), (obs_e, _, _, _, info_e) = (env.step(action) for env in envs)
    finally:
        for env in envs:
            env.close()


def test_an_egl_plugin_that_does_not_load_is_an_error():
    assert "failed to load" in _egl_failure.__wrapped__("/nonexistent/eglRenderer.so")


def test_egl_that_cannot_initialise_is_an_error_not_the_end_of_the_process(
    arm, egl_available, monkeypatch
):
    """The plug-in exit()s when EGL does not start; the scene must raise instead."""
    monkeypatch.setenv("__EGL_VENDOR_LIBRARY_FILENAMES", "/nonexistent/egl_vendor.json")
    probe = _egl_failure.__wrapped__
    plugin = importlib.util.find_spec("eglRenderer").origin
    if probe(plugin) is None:
        pytest.skip("this EGL stack does not read __EGL_VENDOR_LIBRARY_FILENAMES (no glvnd)")
    monkeypatch.setattr(scene_module, "_egl_failure", probe)  # uncached, in this environment
    with pytest.raises(SimulationError, match="EGL did not initialise"):
        LaparoscopeScene(arm, "A", renderer="egl")
    with pytest.raises(SimulationError, match="EGL did not initialise"):
        LapRecoverEnv(renderer="egl")
