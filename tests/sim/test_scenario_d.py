"""Scenario D: the abdominal cavity, endoscope optics, breathing and the second instrument."""

import hashlib

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import lapctl  # noqa: F401  (registers the envs)
from lapctl.errors import ConfigurationError
from lapctl.sim.breathing import Breathing
from lapctl.sim.envs import CONTROL_PERIOD_S, TISSUE_MARGIN_M
from lapctl.sim.optics import EndoscopeOptics
from lapctl.task import BENCH_SCENARIOS, SCENARIOS

IDS = ["lapctl/LapRecover-v0", "lapctl/LapTrack-v0"]


def _digest(frames):
    h = hashlib.sha256()
    for f in frames:
        h.update(np.ascontiguousarray(f).tobytes())
    return h.hexdigest()


def test_d_is_a_scenario_but_not_in_the_default_benchmark():
    assert "D" in SCENARIOS and BENCH_SCENARIOS == ("A", "B", "C")


@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("action_mode", ["discrete", "continuous"])
def test_both_env_checkers_in_d(env_id, action_mode):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id, scenario="D", action_mode=action_mode, image_size=64, max_steps=8)
    gym_check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped, warn=True)
    env.close()


def _rollout(env_id, seed, steps=10, **kwargs):
    env = gym.make(env_id, scenario="D", image_size=64, **kwargs)
    try:
        obs, info = env.reset(seed=seed)
        env.action_space.seed(seed)
        frames, infos = [obs], [info]
        for _ in range(steps):
            obs, _, term, trunc, info = env.step(env.action_space.sample())
            frames.append(obs)
            infos.append(info)
            if term or trunc:
                break
    finally:
        env.close()
    return frames, infos


def _same_info(a, b):
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(np.asarray(a[key]), np.asarray(b[key]), err_msg=key)


@pytest.mark.parametrize("env_id", IDS)
def test_same_seed_same_frames_and_info(env_id):
    fa, ia = _rollout(env_id, 3)
    fb, ib = _rollout(env_id, 3)
    fc, _ = _rollout(env_id, 4)
    assert _digest(fa) == _digest(fb)
    for a, b in zip(ia, ib, strict=True):
        _same_info(a, b)
    assert _digest(fa) != _digest(fc)


def test_d_frames_differ_from_a_and_are_noisy():
    frames = {}
    for sc in ("A", "D"):
        env = gym.make("lapctl/LapRecover-v0", scenario=sc, image_size=64)
        frames[sc], _ = env.reset(seed=0)
        env.close()
    assert frames["D"].shape == frames["A"].shape and frames["D"].dtype == np.uint8
    assert np.abs(frames["D"].astype(int) - frames["A"].astype(int)).mean() > 20
    # the optics' vignetting and field stop: the corners are far darker than the centre
    d = frames["D"].astype(float).mean(axis=-1)
    assert d[:4, :4].mean() < 0.3 * d[24:40, 24:40].mean()


def test_a_farther_wall_is_darker():
    """Retracting the scope darkens the image (the tip light's inverse-square fall-off)."""
    env = gym.make("lapctl/LapRecover-v0", scenario="D", clutter=False, breathing_amplitude_m=0.0)
    obs, info = env.reset(seed=1, options={"features": (0.0, 0.0, 0.15)})
    means = [obs.mean()]
    for _ in range(3):
        obs, _, _, _, info = env.step(5)  # joint8-: retract 10 mm
        assert not info["refused_motion"]
        means.append(obs.mean())
    env.close()
    assert all(b < a for a, b in zip(means, means[1:], strict=False)), means
    assert means[-1] < 0.85 * means[0], means


def test_breathing_follows_the_formula_and_zero_turns_it_off():
    env = gym.make("lapctl/LapTrack-v0", scenario="D", image_size=32, clutter=False)
    _, info = env.reset(seed=0)
    offsets = [info["tissue_offset_m"]]
    for _ in range(30):
        _, _, _, _, info = env.step(6)
        offsets.append(info["tissue_offset_m"])
    env.close()
    t = np.arange(31) * CONTROL_PERIOD_S
    phase = 0.5 * (1 - np.cos(2 * np.pi * 12 / 60 * t))
    expected = phase[:, None] * np.array([0.010, 0.0, 0.004])
    np.testing.assert_allclose(np.array(offsets), expected, atol=1e-12)
    assert np.array(offsets)[:, 0].max() == pytest.approx(0.010, abs=1e-9)  # peak at t = 2.5 s
    for kwargs in ({"breathing_amplitude_m": 0}, {"breathing_rate_bpm": 0}):
        env = gym.make("lapctl/LapTrack-v0", scenario="D", image_size=32, **kwargs)
        env.reset(seed=0)
        for _ in range(5):
            _, _, _, _, info = env.step(6)
            assert not info["tissue_offset_m"].any()
        env.close()
    env = gym.make("lapctl/LapTrack-v0", scenario="A", image_size=32)
    _, info = env.reset(seed=0)
    assert info["tissue_offset_m"].tolist() == [0.0, 0.0, 0.0] and not info["clutter_active"]
    env.close()


def test_breathing_arguments():
    assert Breathing(amplitude_m=0.003).amplitude_m == (0.003, 0.003)
    assert Breathing(rate_bpm=30, amplitude_m=(0.01, 0.0)).offset_m(1.0).tolist() == [
        pytest.approx(0.01),
        0.0,
        0.0,
    ]
    for bad in ({"amplitude_m": -0.001}, {"amplitude_m": (0.01, 0.0, 0.0)}, {"rate_bpm": 120}):
        with pytest.raises(ConfigurationError):
            Breathing(**bad)
    with pytest.raises(ConfigurationError, match="scenario D's option"):
        gym.make("lapctl/LapTrack-v0", scenario="A", breathing_rate_bpm=12)
    with pytest.raises(ConfigurationError, match="scenario D's option"):
        gym.make("lapctl/LapRecover-v0", scenario="B", clutter=True)
    with pytest.raises(ConfigurationError, match="optics must be"):
        gym.make("lapctl/LapRecover-v0", scenario="D", optics="smoky")


def test_the_scope_keeps_its_margin_from_the_breathing_wall():
    """Inserting the scope stops 5 mm from the cavity wall at either end of the breath.

    The episode would end when the scope passes the marker, so the arm's motion
    check (the first part of a step) is driven alone.
    """
    env = gym.make("lapctl/LapRecover-v0", scenario="D", image_size=32, clutter=False)
    env.reset(seed=0)
    u = env.unwrapped
    refusals, clearances = [], []
    for _ in range(12):
        refusals.append(u._move_arm(4))  # joint8+: insert 10 mm
        # the clearance at every phase of the breath, not only the current one
        for s in np.linspace(0.0, 1.0, 6):
            clearances.append(u._tissue_clearance_m(u._q, s * u.breathing.peak_m))
    env.close()
    assert refusals[0] is False and refusals[-1] is True
    assert TISSUE_MARGIN_M - 5e-4 <= min(clearances) < 0.02, min(clearances)


def _occluded_episode(env_id, seed, clutter, action):
    env = gym.make(env_id, scenario="D", image_size=64, clutter=clutter, max_steps=60)
    _, info = env.reset(seed=seed)
    infos = [info]
    for _ in range(60):
        _, _, term, trunc, info = env.step(action)
        infos.append(info)
        if term or trunc:
            break
    env.close()
    return infos


def test_the_second_instrument_hides_the_target_and_the_ground_truth_says_so():
    """Seed 2 of the tracking task has a pass that hides the whole marker for some steps."""
    with_clutter = _occluded_episode("lapctl/LapTrack-v0", 2, True, 6)
    without = _occluded_episode("lapctl/LapTrack-v0", 2, False, 6)
    active = [i for i in with_clutter if i["clutter_active"]]
    assert active and not with_clutter[0]["clutter_active"]
    full = [i for i in active if i["clutter_occlusion"] == 1.0]
    assert full and all(i["marker_visible_fraction"] == 0.0 for i in full)
    partial = [i for i in active if 0.0 < i["clutter_occlusion"] < 1.0]
    assert partial
    assert all(i["clutter_occlusion"] == 0.0 for i in with_clutter if not i["clutter_active"])
    # the ground truth is where the marker is: the same with and without the second instrument
    for a, b in zip(with_clutter, without, strict=True):
        np.testing.assert_array_equal(a["features"], b["features"])
        assert a["features_source"] == b["features_source"]
        if not a["clutter_active"]:
            assert a["marker_visible_fraction"] == b["marker_visible_fraction"]
    assert not any(i["clutter_active"] for i in without)


def test_some_episodes_have_no_pass():
    actives = [
        any(i["clutter_active"] for i in _occluded_episode("lapctl/LapTrack-v0", s, True, 6))
        for s in (0, 1, 2)
    ]
    assert actives == [False, False, True]


def test_smoke_and_other_optics():
    frames = {}
    for name, optics in (("clear", None), ("smoke", EndoscopeOptics(smoke_density_per_m=20.0))):
        env = gym.make("lapctl/LapRecover-v0", scenario="D", image_size=64, optics=optics)
        frames[name], _ = env.reset(seed=0)
        env.close()
    centre = (slice(16, 48), slice(16, 48))
    # smoke pulls the image towards the grey airlight: less contrast
    assert frames["smoke"][centre].std() < 0.8 * frames["clear"][centre].std()


@pytest.fixture(scope="module")
def egl_available():
    from lapctl.errors import SimulationError
    from lapctl.kinematics.arm import LaparoscopeArm
    from lapctl.sim.scene import LaparoscopeScene

    try:
        LaparoscopeScene(LaparoscopeArm(), "D", renderer="egl").close()
    except SimulationError as exc:
        pytest.skip(f"the EGL plug-in cannot load here: {exc}")


#: Bounds for D. Measured on Mesa's llvmpipe against TinyRenderer at the states below
#: (128 and 512 px): mean absolute difference at most 16.9 / 15.7 / 9.1 (R / G / B), at
#: most 0.6 % of the pixels differing by more than 64, EGL's mean 0.93 of
#: TinyRenderer's, the second instrument's mask differing on at most 0.2 % of the pixels.
#: Rendered with ambient light and the appearance's specular coefficient (which EGL's
#: fixed shader ignores), the renderers differ by EGL's own shading of the surface colour.
D_MAX_MEAN_ABS_DIFF = np.array([22.0, 22.0, 14.0])
D_DARKER = (0.88, 1.0)


@pytest.mark.parametrize("size", [128, 512])
def test_egl_draws_d_close_to_tinyrenderer(size, egl_available):
    """Same cavity, looks, instruments and masks: tracking seed 2, whose pass hides the marker."""
    from lapctl.sim.optics import depth_buffer_to_metric
    from lapctl.vision import fit_ellipse_moments

    envs = {
        r: gym.make("lapctl/LapTrack-v0", scenario="D", renderer=r, image_size=size)
        for r in ("tiny", "egl")
    }
    checked_clutter = 0
    try:
        for env in envs.values():
            env.reset(seed=2)
        for step in range(46):
            if step in (0, 30, 34, 38, 45):
                out = {}
                for r, env in envs.items():
                    u = env.unwrapped
                    out[r] = u._scene.render_layers(u.arm.camera_pose(u._q), u.render_camera)
                tiny, egl = out["tiny"], out["egl"]
                diff = np.abs(tiny.rgb.astype(int) - egl.rgb.astype(int))
                assert np.all(diff.reshape(-1, 3).mean(axis=0) <= D_MAX_MEAN_ABS_DIFF)
                assert (diff.max(axis=-1) > 64).mean() <= 0.01
                ratio = egl.rgb.reshape(-1, 3).mean(axis=0) / tiny.rgb.reshape(-1, 3).mean(axis=0)
                assert np.all((ratio > D_DARKER[0]) & (ratio < D_DARKER[1])), ratio
                cam = envs["tiny"].unwrapped.render_camera
                z = [
                    depth_buffer_to_metric(o.depth_buffer, cam.near_m, cam.far_m)
                    for o in out.values()
                ]
                assert np.median(np.abs(z[0] - z[1])) < 5e-4
                assert (tiny.clutter_mask != egl.clutter_mask).mean() <= 0.005
                checked_clutter += int(tiny.clutter_mask.any())
                if tiny.marker_mask.sum() > 20 and egl.marker_mask.sum() > 20:
                    a = fit_ellipse_moments(tiny.marker_mask.astype(float))
                    b = fit_ellipse_moments(egl.marker_mask.astype(float))
                    assert np.hypot(*np.subtract(a.center, b.center)) <= 1.5
                    assert abs(b.major / a.major - 1.0) <= 0.08
            for env in envs.values():
                env.step(6)
    finally:
        for env in envs.values():
            env.close()
    assert checked_clutter >= 2  # the second instrument was in view, and drawn by both


def test_randomize_draws_the_appearance_from_the_reset_seed():
    from lapctl.sim.appearance import Appearance, AppearanceRanges

    env = gym.make("lapctl/LapRecover-v0", scenario="D", image_size=64, randomize=True)
    obs3, info3 = env.reset(seed=3)
    obs4, info4 = env.reset(seed=4)
    again, info_again = env.reset(seed=3)
    env.close()
    assert np.array_equal(obs3, again) and info3["appearance"] == info_again["appearance"]
    assert info3["appearance"] != info4["appearance"]
    app = Appearance.from_info(info3["appearance"])
    ranges = AppearanceRanges()
    for name in ("light_gain", "fov_y_deg", "noise_std", "smoke_density_per_m", "hue_shift_deg"):
        low, high = getattr(ranges, name)
        assert low <= getattr(app, name) <= high
    # the drawn field of view is the camera's: the ground truth's pinhole camera uses it
    u = gym.make("lapctl/LapRecover-v0", scenario="D", image_size=64, randomize=True).unwrapped
    u.reset(seed=3)
    assert u.camera.fov_y_deg == app.fov_y_deg and u.camera.lens is None
    u.close()
    # range ends: a fixed range gives its value
    fixed = AppearanceRanges(light_gain=(1.3, 1.3), tissue_looks=("bowel",))
    env = gym.make(
        "lapctl/LapTrack-v0", scenario="D", image_size=64, randomize=True, appearance_ranges=fixed
    )
    _, info = env.reset(seed=0)
    env.close()
    assert info["appearance"]["light_gain"] == 1.3 and info["appearance"]["tissue_look"] == "bowel"


def test_without_randomize_d_reports_its_fixed_appearance():
    env = gym.make("lapctl/LapRecover-v0", scenario="D", image_size=64)
    _, a = env.reset(seed=0)
    _, b = env.reset(seed=1)
    env.close()
    same = {k for k in a["appearance"] if a["appearance"][k] == b["appearance"][k]}
    assert same >= {"light_gain", "fov_y_deg", "lens_k1", "hue_shift_deg", "noise_std"}
    assert a["appearance"]["fov_y_deg"] == 70.0 and a["appearance"]["hue_shift_deg"] == 0.0
    for kwargs in ({"scenario": "A", "randomize": True}, {"scenario": "D", "randomize": 1}):
        with pytest.raises(ConfigurationError, match="randomize"):
            gym.make("lapctl/LapRecover-v0", **kwargs)
    with pytest.raises(ConfigurationError, match="appearance_ranges"):
        gym.make("lapctl/LapRecover-v0", scenario="D", appearance_ranges={"light_gain": (1, 2)})


#: :func:`_abc_fingerprint` on main before scenario D (commit 78f8bab, PyBullet 3.2.7's
#: TinyRenderer): adding D must leave A, B and C bit for bit as they were.
ABC_FINGERPRINT = "1e9e58583f4d0f17f9cc1debefa14189f9f84bce6e3b1ac3fca1648b543ab20c"


def _abc_fingerprint():
    """SHA-256 of frames, ground truth and rewards of seeded A, B, C episodes (64 px)."""
    h = hashlib.sha256()
    keys = (
        "features",
        "q",
        "rcm_error",
        "in_tolerance",
        "out_of_bounds",
        "marker_center_px",
        "marker_major_px",
        "marker_depth_m",
        "features_source",
        "world_T_instrument",
        "clearance_tissue_m",
        "clearance_instrument_m",
        "refused_motion",
    )
    for env_id in ("lapctl/LapRecover-v0", "lapctl/LapTrack-v0"):
        for sc in "ABC":
            env = gym.make(env_id, scenario=sc, image_size=64)
            for seed in (0, 1):
                obs, info = env.reset(seed=seed)
                env.action_space.seed(seed)
                for _ in range(6):
                    h.update(obs.tobytes())
                    for k in keys:
                        v = info.get(k)
                        h.update(str(v).encode() if isinstance(v, str) else np.asarray(v).tobytes())
                    obs, r, te, tr, info = env.step(env.action_space.sample())
                    h.update(np.float64(r).tobytes())
                    if te or tr:
                        break
            env.close()
    return h.hexdigest()


def test_scenarios_a_to_c_are_unchanged():
    assert _abc_fingerprint() == ABC_FINGERPRINT


def test_a_motion_longer_than_the_image_blurs_the_whole_frame_instead_of_failing():
    """A sudden sweep (the old view's centre 1 cm from its lens, the scope 5 cm aside)
    would streak past the image: the blur is capped at the image, the step renders."""
    import gymnasium as gym

    env = gym.make("lapctl/LapTrack-v0", scenario="D", image_size=64)
    try:
        env.reset(seed=0)
        u = env.unwrapped
        T = u.arm.camera_pose(u._q)
        turn = np.eye(4)
        turn[0, 3] = 0.05  # the previous camera 5 cm along its own x
        from lapctl.sim.optics import image_motion_px

        raw = image_motion_px(u.render_camera, T @ turn, T, 0.01)  # the uncapped streak
        assert np.hypot(*raw) * u.optics.exposure_fraction > 64  # longer than the image
        u._blur_from, u._centre_depth_m = T @ turn, 0.01
        obs = u._observe()
        assert obs.shape == (64, 64, 3)
        u._blur_from, u._centre_depth_m = T @ turn, 0.01
        cam = u.render_camera
        motion = u._image_motion_px(T, np.full((cam.height, cam.width), 0.5, np.float32))
        assert np.hypot(*motion) * u.optics.exposure_fraction < max(cam.width, cam.height)
    finally:
        env.close()
