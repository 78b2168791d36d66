"""The report's claims, read from the numbers of one ``physalpaca-train
reproduce`` run: each claim with the measurements that test it and a verdict
by the stated criterion.
"""

from __future__ import annotations

import math

from .quality import PARAM_AT
from .reproduce_report import num, pct
from .variants import VARIANTS


def claims(res: dict) -> list:
    """The report's claims, each with the numbers that test it and a verdict
    by the stated criterion. Returns (claim, evidence, verdict) triples."""
    out = []
    c = res["scenarios"]["clean"]["rows"]
    o = res["scenarios"].get("out-of-range", {}).get("rows", {})
    sw = res["scenarios"]["switch"]["rows"]

    def g(rows, name, key):
        return rows.get(name, {}).get(key)

    if all("rho1" in c.get(v, {}) for v in ("alpaca", "residual", "adaptive")):
        ra, rr, rd = (c[v]["rho1"] for v in ("alpaca", "residual", "adaptive"))
        others = [v for v in VARIANTS if v != "alpaca" and "rho1" in c.get(v, {})]
        if ra < 0:
            verdict = "holds" + ("" if all(c[v]["rho1"] > ra for v in others) else
                                 ", but the other variants' errors alternate as much or more")
        else:
            persistent = all(c[v]["rho1"] < ra for v in others)
            verdict = (f"does not hold in the step-to-step sense: alpaca's error is positively correlated step to step "
                       f"(ρ₁ {ra:+.2f}), it swings slowly (Fig. 3) rather than alternating after each update"
                       + ("; its error is the most persistent of the variants" if persistent else ""))
        out.append(("ALPaCA alone has oscillating errors (overshoot, then correction)",
                    f"lag-1 autocorrelation ρ₁ of the one-step error against the noise-free increment, clean tasks: "
                    f"alpaca {ra:+.3f}, residual {rr:+.3f}, adaptive {rd:+.3f} (ρ₁ < 0: an error tends to be followed "
                    "by one of opposite sign)", verdict))
        ea, er = c["alpaca"]["rough"], c["residual"]["rough"]
        na, nr = c["alpaca"]["nrmse_all"], c["residual"]["nrmse_all"]
        oa, orr = g(o, "alpaca", "nrmse_all"), g(o, "residual", "nrmse_all")
        # A measure improves when it falls by more than 2% (smaller changes are within task-to-task noise).
        better = (er < 0.98 * ea) + (nr < 0.98 * na) + (oa is not None and orr is not None and orr < 0.98 * oa)
        out.append(("Adding the nominal model (residual) reduces the oscillations and the error",
                    f"alpaca → residual: roughness (RMS step-to-step change of the error) {ea:.5f} → {er:.5f}; nRMSE "
                    f"over all steps {na:.4f} → {nr:.4f} (clean), {num(oa, '{:.4f}')} → {num(orr, '{:.4f}')} (out of "
                    "range)",
                    {3: "holds", 2: "mostly holds (2 of 3 measures improve by > 2%)",
                     1: "mostly does not hold (1 of 3 measures improves by > 2%)",
                     0: "does not hold (no measure improves by > 2%)"}[better]))
        names = [v for v in VARIANTS if "rough" in c.get(v, {})]
        smooth = min(names, key=lambda v: c[v]["rough"])
        low = min(names, key=lambda v: c[v]["nrmse_all"])
        lownll = min(names, key=lambda v: c[v].get("nll@20", math.inf))
        ev = "; ".join(f"{v}: roughness {c[v]['rough']:.5f}, nRMSE {c[v]['nrmse_all']:.4f}, NLL@20 "
                       f"{num(c[v].get('nll@20'))}" for v in names)
        if smooth == low == "adaptive":
            verdict = "holds"
        else:
            gap_r = c["adaptive"]["rough"] / c[smooth]["rough"] - 1
            gap_n = c["adaptive"]["nrmse_all"] / c[low]["nrmse_all"] - 1
            verdict = (f"does not hold as stated: smoothest is {smooth} (adaptive {100 * gap_r:+.0f}% rougher), lowest "
                       f"nRMSE {low} (adaptive {100 * gap_n:+.0f}%); lowest NLL@20 {lownll}")
        out.append(("The stacked model (adaptive) is the smoothest with the lowest average error", ev + " (clean)", verdict))
    ns = [n for n in PARAM_AT if f"mp@{n}" in c.get("adaptive", {})]
    if ns:
        a, n_, i = c["adaptive"], c["nominal-ls"], c["inverse-ls"]
        N = ns[-1]
        seq = lambda key: "/".join(pct(a[f"{key}@{n}"]) for n in ns)  # noqa: E731
        ev = (f"median relative error after {'/'.join(map(str, ns))} transitions, clean: adaptive m_p {seq('mp')}, "
              f"l {seq('l')}; 90% intervals hold the truth in {pct(a.get(f'mp_cover@{N}'))} (m_p) / "
              f"{pct(a.get(f'l_cover@{N}'))} (l) of tasks at {N}; nominal-ls m_p {pct(n_[f'mp@{N}'])}, l "
              f"{pct(n_[f'l@{N}'])}; inverse-ls m_p {pct(i[f'mp@{N}'])}, l {pct(i[f'l@{N}'])}; out of range adaptive m_p "
              f"{pct(g(o, 'adaptive', f'mp@{N}'))}, l {pct(g(o, 'adaptive', f'l@{N}'))}")
        ok = a[f"mp@{N}"] < 0.05 and a[f"l@{N}"] < 0.05 and a[f"mp@{N}"] <= a[f"mp@{ns[0]}"]
        beats_inv = a[f"mp@{N}"] < i[f"mp@{N}"] and a[f"l@{N}"] < i[f"l@{N}"]
        verdict = (f"holds (within 5% by {N} transitions, far better than the report's least squares)" if ok else
                   f"does not hold (not within 5% after {N} transitions)")
        if ok and not beats_inv:
            verdict += "; but the inverse-dynamics least squares is more accurate still on clean data"
        out.append(("adaptive's physical parameters converge to the truth", ev, verdict))
    if "mp@50" in sw.get("adaptive", {}):
        a, d = sw["adaptive"], sw["adaptive + detection"]
        fkey = next(k for k in sw if k.startswith("adaptive + forgetting"))
        f = sw[fkey]
        ev = (f"switch scenario, new parameters' median errors 20/50 transitions after the change: adaptive m_p "
              f"{pct(a.get('mp@20'))}/{pct(a.get('mp@50'))}, l {pct(a.get('l@20'))}/{pct(a.get('l@50'))}; {fkey} m_p "
              f"{pct(f.get('mp@20'))}/{pct(f.get('mp@50'))}; adaptive + detection m_p {pct(d.get('mp@20'))}/"
              f"{pct(d.get('mp@50'))}, l {pct(d.get('l@20'))}/{pct(d.get('l@50'))}, median delay "
              f"{num(d.get('median_delay'), '{:.0f}')} steps, {num(d.get('false_alarms_per_1000'), '{:.2f}')} false "
              f"alarms / 1000 steps; inverse-ls m_p {pct(sw['inverse-ls'].get('mp@50'))}")
        info = res["scenarios"]["switch"]["info"]
        ev += (f"; an estimate left at the old parameters would be {pct(info.get('unchanged_mp'))} (m_p) / "
               f"{pct(info.get('unchanged_l'))} (l) off")
        slow = a.get("mp@50", 0) > 0.1 or a.get("l@50", 0) > 0.1
        verdict = ("partly: without detection adaptive moves toward the new values but is still "
                   f"{pct(a.get('mp@50'))} (m_p) off after 50 transitions; with detection it re-identifies within "
                   f"{pct(d.get('mp@50'))}" if slow else "holds: adaptive re-identifies after the change without help")
        out.append(("adaptive adapts after a mid-rollout change", ev, verdict))
    a, r = c.get("adaptive", {}), c.get("adaptive-orth", {})
    if "nll@20" in a and "nll@20" in r:
        ev = (f"clean: NLL@20 {a['nll@20']:.3f} vs {r['nll@20']:.3f}, nRMSE@20 {a['rmse@20']:.3f} vs {r['rmse@20']:.3f}, "
              f"m_p@20 {pct(a.get('mp@20'))} vs {pct(r.get('mp@20'))}, l@20 {pct(a.get('l@20'))} vs {pct(r.get('l@20'))} "
              "(adaptive vs adaptive-orth)")
        helps = r["nll@20"] < a["nll@20"] and r.get("mp@20", 1) < a.get("mp@20", 0)
        out.append(("The orthogonality term does not help", ev,
                    "does not hold: adaptive-orth is better" if helps else "holds: adaptive-orth is no better"))
    probe = res.get("residual_probe")
    if probe:
        ev = (f"a cross-validated linear probe reads m_p from residual's θ_net after {probe['n']} transitions with median "
              f"error {pct(probe['probe_mp'])} (l {pct(probe['probe_l'])}); the constant guess (0.3 kg, 1.0 m) is "
              f"{pct(probe['const_mp'])} ({pct(probe['const_l'])}); adaptive's direct read-out "
              f"{pct(c['adaptive'].get('mp@50'))} ({pct(c['adaptive'].get('l@50'))})")
        out.append(("residual's adapted weights have no physical meaning", ev,
                    "holds for a direct read-out (θ_net is not m_p or l); "
                    + ("yet a fitted probe decodes much of (m_p, l) from them: the information is there, the meaning "
                       "is not" if probe["probe_mp"] < 0.5 * probe["const_mp"] else
                       "a fitted linear probe does not decode them well either")))
    return out

