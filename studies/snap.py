"""Study 3 — grid snap of the actuator positions: virtual variable vs plain rounding vs none.

nagumo1d at its defaults (cells of width 20/64 = 0.31; position learning rate 0.05 per step,
i.e. Adam steps of at most ~1/6 of a cell), seeds 0-4, one run per snap mode:

* ``virtual`` — the optimizer keeps a continuous virtual position, the system sees its snap;
* ``round`` — ``x <- snap(x + update)`` (paper eq. xp_update), no memory of sub-cell steps;
* ``none`` — continuous positions (the Gaussian footprint is evaluated off the nodes).

and, as a check that rounding fails for want of memory rather than by construction, ``virtual``
and ``round`` again with a position learning rate of 0.3 (Adam steps up to about one cell, so a
rounded step can move a node): ``virtual_lr0.3``, ``round_lr0.3``.

    .venv/bin/python studies/snap.py [--report]
"""

from __future__ import annotations

import argparse

import numpy as np
from common import load_variants, run_variant
from figures import cost_curves

NAME = "nagumo1d"
SEEDS = (0, 1, 2, 3, 4)
MODES = ("virtual", "round", "none")
FAST = {f"{mode}_lr0.3": {"snap": mode, "position_lr": 0.3} for mode in ("virtual", "round")}


def run_all():
    for seed in SEEDS:
        for mode in MODES:
            r = run_variant("snap", mode, seed, NAME, rates={"snap": mode})
            print(f"{mode:8s} seed {seed}: J {r['eval']['J_controlled']:.2f}", flush=True)
    for seed in SEEDS:
        for variant, rates in FAST.items():
            r = run_variant("snap", variant, seed, NAME, rates=rates)
            print(f"{variant} seed {seed}: J {r['eval']['J_controlled']:.2f}", flush=True)


def report():
    runs = load_variants("snap")
    print("| snap | held-out J per seed | mean J | ratio (mean) | leftmost actuator per seed |")
    print("|---|---|---|---|---|")
    for mode in (*MODES, *FAST):
        records = sorted(runs.get(mode, []), key=lambda r: r["seed"])
        if not records:
            continue
        js = [r["eval"]["J_controlled"] for r in records]
        ratios = [r["eval"]["ratio"] for r in records]
        left = [round(min(r["eval"]["positions"]), 2) for r in records]
        print(
            f"| {mode} | {', '.join(f'{j:.1f}' for j in js)} | {np.mean(js):.2f} ± "
            f"{np.std(js, ddof=1) / np.sqrt(len(js)):.2f} | {np.mean(ratios):.3f} | {left} |"
        )


def draw():
    runs = load_variants("snap")
    print(
        cost_curves(
            runs,
            "nagumo1d: grid snap of the positions (5 seeds each)",
            "snap_curves.png",
            order=[*MODES, *FAST],
        )
    )


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--report", action="store_true")
    if not parser.parse_args().report:
        run_all()
        draw()
    report()


if __name__ == "__main__":
    main()
