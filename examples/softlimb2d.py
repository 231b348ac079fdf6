"""Soft robotic limb co-design from Python: the ``stso train softlimb2d`` run (paper §8.2).

    python examples/softlimb2d.py [OUT]    # default OUT: runs/softlimb2d-example (~13 min, 2 cores)

Ten muscular-hydrostat actuators on a 9 x 3 particle lattice and a CNN policy learn to lift
the tip by one unit against 100x gravity, trained from the best of 6 screened initial designs
(``starts``: 100 iterations each); the final design is evaluated on 1000 held-out
rollouts, and OUT/figures holds the final shapes and a GIF of one rollout.
"""

import sys

import stso_jax as stso

out = sys.argv[1] if len(sys.argv) > 1 else "runs/softlimb2d-example"
run = stso.RunConfig.default("softlimb2d")  # 6 x 100 screening + 400 iterations of 50 rollouts
stso.configure_devices(run.train.rollouts)  # one CPU device per core, before JAX starts

result = stso.train("softlimb2d", out=out, force=True)
if result.status != "completed":
    sys.exit(result.message)

s = result.summary
print(f"held-out state cost ratio {s['state_cost_ratio']:.3f} (controlled / uncontrolled)")
print(
    f"final tip displacement: controlled ({s['tip_controlled_x']:+.3f}, "
    f"{s['tip_controlled_y']:+.3f}), uncontrolled ({s['tip_uncontrolled_x']:+.3f}, "
    f"{s['tip_uncontrolled_y']:+.3f}); target (0, {s['tip_target_y']:g})"
)
print("actuators on particles", [tuple(int(v) for v in p) for p in s["actuator_positions"]])
