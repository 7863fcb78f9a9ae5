"""Property samplers and the 30-bin mapping (densephys.envs.properties)."""

import numpy as np
import pytest

from densephys.envs.properties import (FRICTION_GRID, MASS_GRID, MATERIAL_NAMES, MATERIALS, NUM_BINS, SAMPLERS,
                                       sample_properties)


def test_grid_value_k_is_bin_k():
    assert len(MASS_GRID) == len(FRICTION_GRID) == NUM_BINS == 30
    assert MASS_GRID[0] == pytest.approx(0.11) and MASS_GRID[-1] == pytest.approx(0.20)
    assert FRICTION_GRID[0] == pytest.approx(0.4) and FRICTION_GRID[-1] == pytest.approx(0.7)
    p = sample_properties("grid", np.random.default_rng(0), 3000)
    k_mass = np.rint((p.mass - 0.11) / (0.09 / 29)).astype(int)  # independent of the grid arrays
    k_fric = np.rint((p.friction - 0.4) / (0.3 / 29)).astype(int)
    np.testing.assert_array_equal(p.mass_bin, k_mass)
    np.testing.assert_array_equal(p.friction_bin, k_fric)
    assert set(p.mass_bin) == set(range(30)) and set(p.friction_bin) == set(range(30))  # every bin drawn


def test_bins_clip_outside_the_grid():
    p = sample_properties("uncommon", np.random.default_rng(0), 2000)
    assert p.friction_bin[p.friction > 0.7].min() == 29 and p.friction_bin.min() == 0
    assert p.mass_bin.min() == 0 and p.mass_bin.max() == 29


@pytest.mark.parametrize("name, mass, friction", [
    ("uniform", [(0.11, 0.20)], [(0.4, 0.7)]),
    ("common", [(0.15, 0.16)], [(0.6, 0.8)]),
    ("uncommon", [(0.11, 0.13), (0.18, 0.20)], [(0.4, 0.5), (0.9, 1.0)]),
])
def test_sampler_ranges(name, mass, friction):
    p = sample_properties(name, np.random.default_rng(1), 4000)
    for values, ranges in ((p.mass, mass), (p.friction, friction)):
        inside = np.zeros(len(values), bool)
        for lo, hi in ranges:
            inside |= (values >= lo) & (values <= hi)
            assert ((values >= lo) & (values <= hi)).mean() > 0.8 / len(ranges)  # every range is drawn
        assert inside.all(), name
    assert (p.material == -1).all()


def test_materials_follow_the_paper_table():
    p = sample_properties("materials", np.random.default_rng(2), 3000)
    table = {"plastic": ((0.11, 0.14), (0.4, 0.6)), "wood": ((0.11, 0.14), (0.8, 1.0)), "metal": ((0.17, 0.20), (0.4, 0.6))}
    assert MATERIAL_NAMES == tuple(table) and MATERIALS == table
    for k, name in enumerate(MATERIAL_NAMES):
        sel = p.material == k
        assert 0.3 < sel.mean() < 0.37, name
        (m0, m1), (f0, f1) = table[name]
        assert (p.mass[sel] >= m0).all() and (p.mass[sel] <= m1).all(), name
        assert (p.friction[sel] >= f0).all() and (p.friction[sel] <= f1).all(), name


def test_unknown_sampler_is_refused():
    assert set(SAMPLERS) == {"uniform", "materials", "grid", "common", "uncommon"}
    with pytest.raises(ValueError, match="property_sampler"):
        sample_properties("gaussian", np.random.default_rng(0), 1)
