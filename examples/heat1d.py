"""heat1d co-design from Python: the README's ``stso train heat1d`` run.

    python examples/heat1d.py [OUT]        # default OUT: runs/heat1d-example

Trains policy and actuator positions with the problem's registered defaults and the direct
estimator (the library's default; the paper's pathwise estimator ends near 0.165x the
uncontrolled cost here, see the README), evaluates the final design on 1000 held-out rollouts
and draws OUT/figures/*.png.
"""

import sys

import stso_jax as stso

out = sys.argv[1] if len(sys.argv) > 1 else "runs/heat1d-example"
run = stso.RunConfig.default("heat1d")  # the problem's config and its training defaults
stso.configure_devices(run.train.rollouts)  # one CPU device per core, before JAX starts

# train, evaluate, write the figures; any config field can be set by name, as with --set
result = stso.train("heat1d", out=out, force=True, estimator="direct")
if result.status != "completed":
    sys.exit(result.message)

summary = result.summary
print(
    f"held-out state cost: controlled {summary['state_cost_controlled_mean']:.1f}, "
    f"uncontrolled {summary['state_cost_uncontrolled_mean']:.1f} "
    f"(ratio {summary['state_cost_ratio']:.3f})"
)
print("actuators at", [round(p[0], 3) for p in summary["actuator_positions"]])
last = {k: float(result.history[k][-1]) for k in ("loss", "state_cost_mean", "ess")}
print("last iteration:", last, "| figures in", f"{out}/figures")
