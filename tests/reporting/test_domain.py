"""What summary.md says about novel imagery and fallback routes (riskflow.reporting.domain through summary_markdown)."""

from __future__ import annotations

from riskflow.reporting import domain_summary, summary_markdown

SUMMARY = {"name": "t", "grid": {"width": 10, "height": 10, "pixel_size_m": 0.5, "crs": "EPSG:32633"}, "samples": 4,
           "lambdas": [0.0], "alphas": []}  # fmt: skip


def page(**extra) -> list[str]:
    return summary_markdown({**SUMMARY, **extra}).splitlines()


def test_a_novel_mosaic_opens_with_the_warning():
    domain = domain_summary(47, 100, 1.0, "m", 0.2)
    assert domain["novel_share"] == 0.47 and domain["warning"]
    lines = page(domain=domain)
    assert lines[2].startswith("> **WARNING: this imagery is unlike the model's training data.** 47.0% of the mosaic")
    assert "figures/novelty.png" in lines[2] and "adapt" in lines[2]


def test_a_familiar_mosaic_gets_one_line_and_no_warning():
    lines = page(domain=domain_summary(3, 100, 1.0, "m", 0.2))
    assert not any(x.startswith("> **WARNING") for x in lines)
    assert sum(x.startswith("- Novelty: 3.0% of the mosaic") for x in lines) == 1


def test_the_share_at_the_warning_level_does_not_warn():
    assert not domain_summary(20, 100, 1.0, "m", 0.2)["warning"]


def test_a_fallback_route_is_listed_to_verify_and_not_as_unrouted():
    fallback = {"impassable_m": 14.0, "mean_p_impassable": 0.62, "at": [3, 4], "at_xy": [120.5, 80.0], "crossed_class": "water"}
    paths = [{"id": "p7", "vehicle": "v1", "demand": "d2", "lambdas": [0.0], "p_blocked": 0.4, "fallback": fallback}]
    text = "\n".join(page(paths=paths, unreachable=[{"vehicle": "v1", "demand": "d2", "lambda": 0.0}]))
    assert ("- d2 from v1 (p7): no route on the predicted map; the best possible one crosses 14.0 m of probable water "
            "(mean p_impassable 0.62) near (x 120.5, y 80), P(blocked) 40%: verify before sending anyone") in text
    assert "pairs without a usable route" not in text
