"""Run, plot and compare two protocols from Python (what a notebook cell would do).

The same fetch-and-carry at two speeds: the check's margin and the run's tracking error side
by side, and both runs on one figure. ``python examples/compare_protocols.py [OUT.png]``.
"""

import sys

import sandbox
from sandbox.protocol import Protocol, check


def carry(speed_m_s: float) -> Protocol:
    p = Protocol(setup=3, name=f"carry-{speed_m_s * 1e3:g}mm-s")
    p.ferrofluid("fm", x_m=0.0).liquid("sample", x_m=0.012)
    p.step("fetch", marble="fm", target="sample", speed_m_s=0.001, timeout_s=20)
    p.step("carry", marble="fm", cargo="sample", to_m=-0.01, speed_m_s=speed_m_s, tol_m=0.003)
    return p


def main(png: str | None = None) -> dict:
    out = {}
    results = []
    for v in (0.001, 0.002):
        p = carry(v)
        plan = check(p)
        r = sandbox.run(p, seed=0)
        results.append(r)
        out[p.doc["name"]] = {"margin": min(s["margin"] for s in plan["steps"]),
                              "verdict": plan["verdict"], "status": r.metrics["status"],
                              "carry_mae_mm": r.steps[1].get("mae_mm")}
    for name, row in out.items():
        print(f"{name}: check {row['verdict']} (margin {row['margin']:.2f}), run "
              f"{row['status']}, carry MAE {row['carry_mae_mm']:.3f} mm")
    if png:
        from sandbox.plots import _plt

        plt = _plt()
        fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
        for r, ax in zip(results, axes, strict=True):
            r.plot(ax)
        fig.tight_layout()
        fig.savefig(png)
    return out


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else None)
