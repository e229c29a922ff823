"""Scenario D's appearance randomisation (lapctl.sim.appearance)."""

from __future__ import annotations

import colorsys
import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest

from lapctl.camera import DEFAULT_FOV_Y_DEG, CameraIntrinsics, LensDistortion
from lapctl.errors import ConfigurationError
from lapctl.sim.appearance import (
    APPEARANCE_LIMITS,
    Appearance,
    AppearanceRanges,
    camera_from_info,
    draw_appearance,
)
from lapctl.sim.optics import EndoscopeOptics
from lapctl.sim.tissue_looks import TISSUE_LOOKS

ROOT = Path(__file__).resolve().parents[2]
NUMBERS = tuple(APPEARANCE_LIMITS)


def test_the_same_seed_gives_the_same_appearance_and_another_seed_another() -> None:
    a = draw_appearance(np.random.default_rng(11))
    assert a == draw_appearance(np.random.default_rng(11))
    b = draw_appearance(np.random.default_rng(12))
    assert a != b
    assert all(getattr(a, n) != getattr(b, n) for n in NUMBERS if n != "smoke_density_per_m")


def test_a_thousand_draws_stay_in_their_ranges_and_fill_them() -> None:
    ranges = AppearanceRanges()
    rng = np.random.default_rng(0)
    draws = [draw_appearance(rng, ranges) for _ in range(1000)]
    for name in NUMBERS:
        low, high = getattr(ranges, name)
        values = np.array([getattr(d, name) for d in draws])
        assert values.min() >= low and values.max() <= high, name
        # uniform: the draws reach within 1 % of each end and a tenth falls in each tenth
        assert values.min() - low < 0.01 * (high - low) and high - values.max() < 0.01 * (
            high - low
        )
        counts = np.histogram(values, bins=10, range=(low, high))[0]
        assert counts.min() > 60, (name, counts)
    looks = {d.tissue_look for d in draws}
    seeds = {d.tissue_seed for d in draws}
    assert looks == set(TISSUE_LOOKS) and seeds == set(range(ranges.tissue_variants))


def test_edges_draw_each_number_at_one_end_from_the_same_draws() -> None:
    ranges = AppearanceRanges(smoke_density_per_m=(2.5, 2.5))  # a fixed range stays fixed
    draws = [draw_appearance(np.random.default_rng(s), ranges, edges=True) for s in range(200)]
    for name in NUMBERS:
        low, high = getattr(ranges, name)
        values = {getattr(d, name) for d in draws}
        assert values == ({low} if low == high else {low, high}), name
    # the look and the texture come from the same draws as the uniform draw's, and each
    # end follows the uniform draw's half of the range: the corner nearest to it
    for s in range(20):
        uniform = draw_appearance(np.random.default_rng(s), ranges)
        edge = draw_appearance(np.random.default_rng(s), ranges, edges=True)
        assert (edge.tissue_look, edge.tissue_seed) == (uniform.tissue_look, uniform.tissue_seed)
        for name in NUMBERS:
            low, high = getattr(ranges, name)
            if low != high:
                nearer = low if getattr(uniform, name) < (low + high) / 2 else high
                assert getattr(edge, name) == nearer, (s, name)
    with pytest.raises(ConfigurationError, match="edges must be true or false"):
        draw_appearance(np.random.default_rng(0), edges="yes")  # type: ignore[arg-type]


def test_a_fixed_range_is_that_value_and_leaves_the_other_draws_alone() -> None:
    free = draw_appearance(np.random.default_rng(3))
    fixed = draw_appearance(
        np.random.default_rng(3), AppearanceRanges(smoke_density_per_m=(2.5, 2.5))
    )
    assert fixed.smoke_density_per_m == 2.5
    assert dataclasses.replace(fixed, smoke_density_per_m=free.smoke_density_per_m) == free
    only_bowel = AppearanceRanges(tissue_looks=("bowel",), tissue_variants=1)
    a = draw_appearance(np.random.default_rng(4), only_bowel)
    assert (a.tissue_look, a.tissue_seed) == ("bowel", 0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"light_gain": (1.4, 0.7)}, "low <= high"),
        ({"ambient": (0.0, 1.5)}, r"within \[0, 1\]"),
        ({"noise_std": (float("nan"), 0.01)}, "finite"),
        ({"fov_y_deg": 70.0}, "range"),
        ({"hue_shift_deg": (-5.0, 5.0, 1.0)}, "range"),
        ({"specular_coeff": ("0.1", 0.2)}, "finite"),
        ({"lens_k1": (-0.2, -0.05), "lens_k2": (0.0, 0.02)}, "folds over"),
        ({"tissue_looks": ()}, "non-empty"),
        ({"tissue_looks": "liver"}, "non-empty"),
        ({"tissue_looks": ("liver", "spleen")}, "spleen"),
        ({"tissue_looks": ("liver", "liver")}, "repeat"),
        ({"tissue_variants": 0}, "tissue_variants"),
        ({"tissue_variants": True}, "tissue_variants"),
    ],
)
def test_bad_ranges_are_refused(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        AppearanceRanges(**kwargs)


def test_the_ends_of_the_ranges_are_appearances_and_the_defaults_lie_inside() -> None:
    ranges = AppearanceRanges()
    low, high = ranges.low(), ranges.high()
    default = Appearance.default()
    for name in NUMBERS:
        lo, hi = getattr(ranges, name)
        assert getattr(low, name) == lo and getattr(high, name) == hi
        assert lo <= getattr(default, name) <= hi, name
    assert default.tissue_look in ranges.tissue_looks


def test_bad_appearances_are_refused() -> None:
    good = Appearance.default()
    for change, match in (
        ({"tissue_look": "spleen"}, "tissue_look"),
        ({"tissue_seed": -1}, "tissue_seed"),
        ({"tissue_seed": 1.5}, "tissue_seed"),
        ({"light_gain": 30.0}, "light_gain"),
        ({"fov_y_deg": float("inf")}, "fov_y_deg"),
        ({"lens_k1": -0.3, "lens_k2": 0.0}, "folds over"),
    ):
        with pytest.raises(ConfigurationError, match=match):
            dataclasses.replace(good, **change)
    with pytest.raises(ConfigurationError, match="Generator"):
        draw_appearance(np.random.RandomState(0))  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="AppearanceRanges"):
        draw_appearance(np.random.default_rng(0), {"light_gain": (1, 2)})  # type: ignore[arg-type]


def test_to_info_is_json_and_comes_back() -> None:
    a = draw_appearance(np.random.default_rng(5))
    info = a.to_info()
    assert set(info) == {f.name for f in dataclasses.fields(Appearance)}
    assert all(type(v) in (str, int, float) for v in info.values())
    assert Appearance.from_info(json.loads(json.dumps(info))) == a
    with pytest.raises(ConfigurationError, match="missing: lens_k2"):
        Appearance.from_info({k: v for k, v in info.items() if k != "lens_k2"})
    with pytest.raises(ConfigurationError, match="unknown: zoom"):
        Appearance.from_info({**info, "zoom": 2.0})


def test_the_optics_and_the_camera_share_the_drawn_calibration() -> None:
    a = draw_appearance(np.random.default_rng(6))
    optics = a.optics()
    assert (optics.light_gain, optics.ambient, optics.noise_std, optics.smoke_density_per_m) == (
        a.light_gain,
        a.ambient,
        a.noise_std,
        a.smoke_density_per_m,
    )
    assert optics.distortion == LensDistortion(a.lens_k1, a.lens_k2) == a.lens
    cam = a.camera(CameraIntrinsics(256, 256, near_m=0.003))
    assert cam.lens == optics.distortion and cam.fov_y_deg == a.fov_y_deg
    assert (cam.width, cam.near_m) == (256, 0.003)
    # the other optics parameters come from the base
    base = EndoscopeOptics(vignetting=0.5, exposure_fraction=0.0)
    kept = a.optics(base)
    assert (kept.vignetting, kept.exposure_fraction) == (0.5, 0.0)
    assert kept.light_gain == a.light_gain
    # scenario D without randomisation is the optics' defaults
    assert Appearance.default().optics() == EndoscopeOptics()
    assert Appearance.default().camera(CameraIntrinsics()).fov_y_deg == DEFAULT_FOV_Y_DEG
    with pytest.raises(ConfigurationError, match="EndoscopeOptics"):
        a.optics(base={"light_gain": 1.0})  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="CameraIntrinsics"):
        a.camera((128, 128))  # type: ignore[arg-type]


def test_camera_from_info_is_the_appearances_camera() -> None:
    a = draw_appearance(np.random.default_rng(8))
    base = CameraIntrinsics(128, 128)
    assert camera_from_info({"appearance": a.to_info()}, base) == a.camera(base)
    assert camera_from_info({}, base) is None
    with pytest.raises(ConfigurationError, match="lens_k1"):
        camera_from_info({"appearance": {"fov_y_deg": 70.0}}, base)
    with pytest.raises(ConfigurationError, match="fov_y_deg"):
        camera_from_info({"appearance": {**a.to_info(), "fov_y_deg": 0.0}}, base)


# --- colour -------------------------------------------------------------------------------


def _frame(seed: int = 0, shape: tuple[int, int] = (48, 64)) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (*shape, 3), dtype=np.uint8)


def test_apply_colour_with_no_shift_is_the_identity() -> None:
    frame = _frame()
    out = Appearance.default().apply_colour(frame)
    assert np.array_equal(out, frame) and out is not frame
    # a whole turn of hue is no shift either
    turned = dataclasses.replace(Appearance.default(), hue_shift_deg=-180.0)
    back = dataclasses.replace(turned, hue_shift_deg=180.0)
    assert np.array_equal(turned.apply_colour(frame), back.apply_colour(frame))


def test_apply_colour_is_the_hsv_shift_pixel_by_pixel() -> None:
    a = dataclasses.replace(
        Appearance.default(), hue_shift_deg=25.0, saturation_scale=0.8, brightness_scale=1.1
    )
    frame = _frame(1)
    out = a.apply_colour(frame)
    expected = np.empty_like(frame)
    for idx in np.ndindex(frame.shape[:2]):
        h, s, v = colorsys.rgb_to_hsv(*(frame[idx] / 255.0))
        rgb = colorsys.hsv_to_rgb((h + 25.0 / 360.0) % 1.0, min(1.0, s * 0.8), min(1.0, v * 1.1))
        expected[idx] = np.rint(np.array(rgb) * 255.0)
    assert np.abs(out.astype(int) - expected).max() <= 1


def test_apply_colour_changes_only_the_masked_pixels_and_refuses_bad_input() -> None:
    a = dataclasses.replace(Appearance.default(), hue_shift_deg=40.0)
    frame = _frame(2)
    mask = np.zeros(frame.shape[:2], bool)
    mask[10:20, 5:30] = True
    out = a.apply_colour(frame, mask)
    assert np.array_equal(out[~mask], frame[~mask])
    assert np.array_equal(out[mask], a.apply_colour(frame)[mask])
    assert not np.array_equal(out[mask], frame[mask])
    for bad, match in (
        ((frame.astype(float), None), "uint8"),
        ((frame[..., 0], None), "shape"),
        ((frame, mask[:5]), "mask"),
        ((frame, mask.astype(int)), "mask"),
    ):
        with pytest.raises(ConfigurationError, match=match):
            a.apply_colour(*bad)


def test_the_marker_colour_is_the_base_with_its_hue_shifted() -> None:
    base = (0.05, 0.85, 0.25, 1.0)
    assert Appearance.default().marker_rgba(base) == pytest.approx(base)
    a = dataclasses.replace(Appearance.default(), marker_hue_shift_deg=-8.0)
    h0 = colorsys.rgb_to_hsv(*base[:3])[0] * 360
    h1 = colorsys.rgb_to_hsv(*a.marker_rgba(base)[:3])[0] * 360
    assert h1 - h0 == pytest.approx(-8.0)
    with pytest.raises(ConfigurationError, match="base_rgba"):
        a.marker_rgba((1.2, 0.0, 0.0, 1.0))


@pytest.mark.parametrize("background", ["textured", "fat"])
def test_a_colour_model_learnt_on_the_default_marker_finds_the_marker_at_the_range_edges(
    background: str,
) -> None:
    """The measurement behind the marker's hue range, at its edges and well outside them."""
    from lapctl.sim.tissue_looks import tissue_look_texture
    from lapctl.vision import MarkerTracker
    from lapctl.vision.synthetic import MARKER_RGB, draw_ellipse, tissue_background

    rng = np.random.default_rng(0)
    if background == "textured":
        bg = tissue_background((128, 128), rng, textured=True)
    else:
        bg = np.ascontiguousarray(tissue_look_texture("fat", seed=3, size=256)[64:192, 64:192])
    base = tuple(c / 255 for c in MARKER_RGB) + (1.0,)
    low, high = AppearanceRanges().marker_hue_shift_deg

    def found(shift: float, trial: int) -> bool:
        r = np.random.default_rng(trial)
        c, c2 = r.uniform(30, 98, 2), r.uniform(30, 98, 2)
        a, major = r.uniform(0, np.pi), r.uniform(12, 24)
        tracker = MarkerTracker.from_reference(
            draw_ellipse(bg, tuple(c), major, major * 0.7, a, MARKER_RGB)
        )
        rgba = dataclasses.replace(Appearance.default(), marker_hue_shift_deg=shift).marker_rgba(
            base
        )
        colour = tuple(int(round(255 * v)) for v in rgba[:3])
        tracker.reset()  # a global search of the whole frame
        est = tracker.update(draw_ellipse(bg, tuple(c2), major, major * 0.7, a, colour))
        return bool(est.found and np.hypot(*(est.center - c2)) < 1.0)

    assert all(found(shift, t) for shift in (low, high) for t in range(5))
    assert not all(found(shift, t) for shift in (-40.0, 40.0) for t in range(5))


# --- the documented ranges ----------------------------------------------------------------


def test_the_docs_table_is_the_default_ranges() -> None:
    text = (ROOT / "docs" / "concepts" / "optics.rst").read_text()
    rows = {
        name: re.split(r"\s{2,}", rest)[0]  # the table's second column: the default
        for name, rest in re.findall(r"^``(\w+)``\s+(\S.*?)\s*$", text, flags=re.M)
    }
    ranges = AppearanceRanges()
    for name in NUMBERS:
        low, high = getattr(ranges, name)
        assert name in rows, f"the docs table has no row for {name}"
        numbers = re.findall(r"-?\d+(?:\.\d+)?", rows[name].replace("\u2212", "-"))
        assert [float(x) for x in numbers[:2]] == [low, high], (name, rows[name])
    assert rows["tissue_looks"].split(", ") == list(ranges.tissue_looks)
    assert int(rows["tissue_variants"].split()[0]) == ranges.tissue_variants


def test_the_default_ranges_are_built_and_checked_once_not_per_draw():
    # checking every lens the ranges can draw costs tens of ms: not at every randomised reset
    import numpy as np

    from lapctl.sim import appearance

    appearance._default_ranges.cache_clear()
    for seed in range(3):
        appearance.draw_appearance(np.random.default_rng(seed))
    assert appearance._default_ranges.cache_info().misses == 1
