"""The tissue looks (lapctl.sim.tissue_looks): seeded, distinct, written as PNGs PyBullet loads."""

from __future__ import annotations

import itertools

import cv2
import numpy as np
import pytest

from lapctl.errors import ConfigurationError
from lapctl.sim.tissue_looks import TISSUE_LOOKS, tissue_look_texture, write_tissue_look

SIZE = 128


@pytest.mark.parametrize("look", TISSUE_LOOKS)
def test_a_look_is_deterministic_in_its_seed(look):
    a = tissue_look_texture(look, 3, SIZE)
    assert a.shape == (SIZE, SIZE, 3) and a.dtype == np.uint8
    assert np.array_equal(a, tissue_look_texture(look, 3, SIZE))
    assert not np.array_equal(a, tissue_look_texture(look, 4, SIZE))


def test_the_looks_are_distinct_in_colour():
    means = {
        look: tissue_look_texture(look, 0, SIZE).reshape(-1, 3).mean(axis=0) / 255
        for look in TISSUE_LOOKS
    }
    for a, b in itertools.combinations(TISSUE_LOOKS, 2):
        assert np.linalg.norm(means[a] - means[b]) > 0.1, (a, b)
    assert means["liver"].sum() < min(
        means[k].sum() for k in TISSUE_LOOKS if k != "liver"
    )  # darkest
    assert means["fat"][1] - means["fat"][2] > 0.25  # yellow


@pytest.mark.parametrize("look", TISSUE_LOOKS)
def test_a_look_has_vessels_structure_and_wet_spots(look):
    img = tissue_look_texture(look, 1, 256).astype(float)
    grey = img.mean(axis=2)
    assert grey.std() > 8  # not a flat colour
    spots = img.min(axis=2) > 230  # near-white specular highlights
    assert 0.0005 < spots.mean() < 0.03
    # vessels (and lobule borders, folds): thin structures darker than around them
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (9, 9))
    thin_dark = cv2.morphologyEx(grey.astype(np.float32), cv2.MORPH_BLACKHAT, kernel) > 12
    assert thin_dark.mean() > 0.005


def test_the_png_is_the_texture_and_pybullet_loads_it(tmp_path):
    import pybullet as p

    path = write_tissue_look(tmp_path / "liver.png", "liver", seed=5, size=SIZE)
    back = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
    assert np.array_equal(back, tissue_look_texture("liver", 5, SIZE))
    client = p.connect(p.DIRECT)
    try:
        assert p.loadTexture(str(path), physicsClientId=client) >= 0
    finally:
        p.disconnect(client)


def test_bad_arguments_are_refused(tmp_path):
    with pytest.raises(ConfigurationError, match="tissue look"):
        tissue_look_texture("spleen", 0)
    with pytest.raises(ConfigurationError, match="seed"):
        tissue_look_texture("liver", -1)
    with pytest.raises(ConfigurationError, match="size"):
        tissue_look_texture("liver", 0, size=8)
    with pytest.raises(ConfigurationError, match=".png"):
        write_tissue_look(tmp_path / "liver.jpg", "liver", 0)
    assert not list(tmp_path.iterdir())
