"""How often the K = 16 force-space controller's 90% interval holds the pole once it balances.

    python train/scripts/balance_intervals.py

12 random plants (m_p in [0.15, 0.45], l in [0.5, 1.2], viscous friction), 300 steps of swing-up and
balance at sigma 1e-3 from rest near the bottom, `Controller.pretrained("force-physics",
max_hypotheses=16, smoothing=...)` for each filter: whether the pole is up over the last 100 steps,
whether the truth is inside the estimate's 90% interval (`Controller.estimate_interval`, the box the
cautious design checks), whether |median - truth| < 1.645 sd + 0.02 (the moment-matched check), and the
median relative errors of the median (`Controller.estimate`). A diagnosis aid (docs/control.md), not
part of the evaluation.
"""
import numpy as np, physalpaca
def wrapped_upright_error(t): return (t - np.pi + np.pi) % (2*np.pi) - np.pi
res = {}
for sm in ("compensated", "whiten", "integral", "binomial"):
    ok = 0; in_box = 0; errs = []
    for seed in range(12):
        rng0 = np.random.default_rng(100 + seed)
        m_p, l = rng0.uniform(0.15, 0.45), rng0.uniform(0.5, 1.2)
        plant = physalpaca.CartPole(pole_mass=m_p, pole_length=l, cart_friction=0.4, pivot_damping=0.01, dt=0.05, substeps=4)
        ctl = physalpaca.Controller.pretrained("force-physics", max_hypotheses=16, smoothing=sm)
        rng = np.random.default_rng(seed)
        state = np.array([0.0, 0.0, 0.05, 0.0]); th = []
        for _ in range(300):
            measured = state + 1e-3 * rng.standard_normal(4)
            force = ctl.act(measured)
            nxt = plant.step(state, force)
            ctl.observe(measured, force, nxt + 1e-3 * rng.standard_normal(4))
            th.append(nxt[2]); state = nxt
        up = all(abs(wrapped_upright_error(t)) < 0.2 for t in th[-100:])
        est, std = ctl.estimate, ctl.estimate_std
        inside = bool(np.all(np.abs(est - [m_p, l]) < 1.645 * std + 0.02))
        box = ctl.estimate_interval
        boxed = bool(box[0, 0] <= m_p <= box[0, 1] and box[1, 0] <= l <= box[1, 1])
        ok += inside; in_box += boxed
        errs.append(np.abs(est / [m_p, l] - 1))
        print(sm, seed, "up", up, "inside", inside, "in 90% box", boxed, np.round(est, 3), np.round([m_p, l], 3), np.round(std, 3))
    print(sm, "inside (1.645 sd + 0.02)", ok, "/12, in the 90% box", in_box, "/12, median rel err", np.round(np.median(errs, axis=0), 3))
