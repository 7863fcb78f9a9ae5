"""The ablation's claims are judged from the table rows (no runs needed)."""

from densephys.experiments.ablation import _ablation_targets


def _row(name, friction, mass, n=3, std=0.1):
    return {"name": name, "friction": {"mean": friction, "std": std, "n": n}, "mass": {"mean": mass, "std": std, "n": n}}


LABELS = {"slow_push": "slow push", "slide": "sliding", "collide": "collision",
          "slow_push_collide": "slow push + collision", "slide_collide": "sliding + collision"}


def test_the_paper_order_passes_every_claim():
    rows = [_row("slow_push", 8.9, 9.8), _row("slide", 4.1, 9.2), _row("collide", 6.6, 7.0),
            _row("slow_push_collide", 5.9, 6.8), _row("slide_collide", 3.8, 4.2)]
    out = "\n".join(_ablation_targets({"rows": rows, "labels": LABELS}))
    assert "**no**" not in out and out.count("**yes**") == 4
    assert "sliding (4.10) better than slow push (8.90) for friction: **yes**; gap 4.80, below by more" in out
    # worst mass with a collision is collision alone (7.0), best without is sliding (9.2)
    assert "worst with: collision 7.00, best without: sliding 9.20): **yes**; gap 2.20, below by more" in out


def test_a_set_without_collision_reading_mass_fails_the_claim():
    rows = [_row("slow_push", 9.0, 9.8), _row("slide", 9.5, 6.0), _row("collide", 6.6, 7.0),
            _row("slide_collide", 3.8, 4.2)]
    out = "\n".join(_ablation_targets({"rows": rows, "labels": LABELS}))
    assert "better than slow push (9.00) for friction: **no**" in out
    assert "best without: sliding 6.00): **no**; gap -1.00, above by more than 2 standard errors" in out
    assert "sliding + collision best for mass (4.20): **yes**" in out


def test_one_seed_says_the_spread_is_unknown():
    rows = [_row("slide", 5.0, 9.0, n=1, std=None), _row("collide", 7.0, 8.0, n=1, std=None),
            _row("slide_collide", 6.0, 7.5, n=1, std=None)]
    out = "\n".join(_ablation_targets({"rows": rows, "labels": LABELS}))
    assert "sliding + collision best for friction (6.00): **no** (slide as low or lower)" in out
    assert "mass read only with collisions" in out and "spread unknown (fewer than 2 seeds)" in out
    assert "better than slow push" not in out  # no slow-push row: not judged
