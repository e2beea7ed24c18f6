"""Appendix-A style tables and the thesis's figures for a laser campaign result."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from forksight.geometry import Pose2
from forksight.uncertainty import chi2_k2, ellipse_points

COLOURS = {1: "tab:red", 3: "tab:green", 5: "tab:blue"}  # thesis: red 1, green 3, blue 5


def summary(res: dict) -> dict:
    """The headline numbers (what `qualify laser` prints on stdout)."""
    out = {f"scans_{n}": res[f"scans_{n}"] for n in (1, 3, 5)}
    nt, nc = res["nees_test"], res["nees_campaign"]
    out.update(
        nees_mean=res.get("nees_mean"), nees_band95=nt.get("band95"), nees_n=nt.get("n"),
        nees_campaign_mean=nc.get("nees_mean"), nees_campaign_band95=nc.get("band95"),
        negatives=res["negatives"]["identifications"],
        negative_requests=res["negatives"]["requests"],
        random_scenes={k: v for k, v in res["random_scenes"].items()},
        repeatability_sigma=res["repeatability"].get("sigma"),
        timing_ms=res["timing_ms"], elapsed_s=res["elapsed_s"])
    return out


def _table(t: dict, title: str) -> str:
    pct = lambda v: f"{100 * v:.2f} %"  # noqa: E731
    return "\n".join([
        f"**{title}**", "",
        "| | | | |", "|---|---:|---|---:|",
        f"| Theoretical Id. Numb. | {t['theoretical']} | | |",
        f"| Requests | {t['requests']} | | |",
        f"| True Id. Numb. | {t['true']} | Identification Ratio | "
        f"{pct(t['identification_ratio'])} |",
        f"| False Id. Numb. | {t['false']} | False Detection Ratio | "
        f"{pct(t['false_detection_ratio'])} |",
        f"| No Id. Numb. | {t['no_id']} | Unsuccessful Elaboration | "
        f"{pct(t['unsuccessful_elaboration'])} |",
        f"| Zero Id. Numb. | {t['zero']} | Efficiency | {pct(t['efficiency'])} |", ""])


def markdown_tables(res: dict) -> str:
    cc = res["campaign"]
    lines = ["# Laser identifier — metric qualification (simulated, thesis §3.3.3 / App. A)", "",
             f"Seed {res['seed']}; {cc['reps']} identifications per configuration; "
             f"3 movements × {cc['positions']} positions ({cc['step']:.2f} m apart) × "
             f"5 orientations × 1/3/5 scans; pallet worn = {cc['worn']}; "
             f"correct = within {100 * cc['correct_distance']:.0f} cm and "
             f"{cc['correct_angle_deg']:.0f}° of ground truth (the worst identification of a "
             "request is the one counted, as in the thesis). Run time "
             f"{res['elapsed_s'] / 60:.1f} min wall, {res.get('cpu_s', float('nan')) / 60:.1f} "
             "min CPU (one process, one thread, shared machine). Method, choices and limits: "
             "[laser_method.md](laser_method.md).", "", "## Overall", ""]
    for n in ("1", "3", "5"):
        lines.append(_table(res["overall"][n], f"{n} scan{'s' if n != '1' else ''}, overall"))
    for mv, tabs in res["per_movement"].items():
        lines += [f"## {mv.capitalize()} movement", ""]
        for n in ("1", "3", "5"):
            lines.append(_table(tabs[n], f"{mv}: {n} scan{'s' if n != '1' else ''}"))
    nt, nc = res["nees_test"], res["nees_campaign"]
    lines += ["## Covariance honesty (NEES, 3 dof)", "",
              "| sample | n | mean NEES | χ² 95 % band | inside | per-axis e²/σ² (x, y, θ) |",
              "|---|---:|---:|---|---|---|"]
    for name, d in (("independent random poses", nt), ("all campaign identifications", nc)):
        if d.get("n"):
            lines.append(f"| {name} | {d['n']} | {d['nees_mean']:.3f} | "
                         f"[{d['band95'][0]:.3f}, {d['band95'][1]:.3f}] | "
                         f"{'yes' if d['consistent'] else 'NO'} | "
                         f"{', '.join(f'{v:.2f}' for v in d['per_axis_z2'])} |")
    for name, d in (("random poses", nt), ("campaign", nc)):
        if d.get("by_scans"):
            lines.append(f"\nMean NEES by scan count ({name}): " + ", ".join(
                f"{k} scan(s) {v:.3f}" for k, v in d["by_scans"].items()))
    rep = res["repeatability"]
    if rep.get("sigma"):
        m, s = rep["mean"], rep["sigma"]
        lines += ["", "## Repeatability (thesis Fig. 3.51)", "",
                  f"{rep['n']} identifications ({rep['requests']} requests) of one pallet from "
                  "one pose, 1 scan each.", "",
                  "| | X [m] | Y [m] | θ [rad] |", "|---|---:|---:|---:|",
                  f"| Truth | {rep['truth'][0]:.4f} | {rep['truth'][1]:.4f} | "
                  f"{rep['truth'][2]:.4f} |",
                  f"| Mean | {m[0]:.4f} | {m[1]:.4f} | {m[2]:.4f} |",
                  f"| Sigma | {s[0]:.4f} | {s[1]:.4f} | {s[2]:.4f} |",
                  f"| mean reported σ | {np.sqrt(rep['mean_reported_cov'][0][0]):.4f} | "
                  f"{np.sqrt(rep['mean_reported_cov'][1][1]):.4f} | "
                  f"{np.sqrt(rep['mean_reported_cov'][2][2]):.4f} |"]
    neg = res["negatives"]
    lines += ["", "## Scans without any pallet (hard negatives)", "",
              f"{neg['requests']} requests (every scene at 1, 3 and 5 scans): "
              f"**{neg['identifications']} identifications**.", "",
              "| scene kind | requests | identifications |", "|---|---:|---:|"]
    for k, v in neg["by_kind"].items():
        lines.append(f"| {k} | {v['requests']} | {v['identifications']} |")
    if "second_row" in neg["by_kind"]:
        lines += ["", "`second_row` = two rear block rows with no front row, 1.5–4 m away: "
                  "seen within a few degrees of frontal, the only evidence against a pallet "
                  "is a few beams on its last row's sliver within the wear tolerance of the "
                  "block edges — laser-indistinguishable from a worn pallet whose last row "
                  "hides; reported separately (the camera is the thesis's answer), see "
                  "[laser_method.md](laser_method.md)."]
    rnd = res["random_scenes"]
    lines += ["", "## Random warehouse scenes with pallets", "",
              f"{rnd['requests']} requests, {rnd['pallets']} pallet instances in view (loaded, "
              "worn, a second pallet behind, raised plates, distractors): "
              f"{rnd['true']} correct identifications, **{rnd['false']} false**, "
              f"{rnd['no_id']} requests with no identification.", ""]
    lines += ["## Single-request identification time (campaign, this machine, shared CPU)", "",
              "| scans | n | median [ms] | p99 [ms] |", "|---|---:|---:|---:|"]
    for n, t in res["timing_ms"].items():
        if t.get("n"):
            lines.append(f"| {n} | {t['n']} | {t['median']:.1f} | {t['p99']:.1f} |")
    return "\n".join(lines) + "\n"


def _pallet_frame_error(d: dict) -> np.ndarray:
    e = Pose2(*d["truth"]).inverse().compose(Pose2(*d["pose"]))
    return e.as_array()


def write_figures(res: dict, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    ids = res["identifications"]
    cfgs = res["configurations"]
    movements = list(res["per_movement"])
    # 1. 95 % ellipses of the identifications per pose, magnified (App. A Fig. A.1/A.3/A.5)
    mag = 10.0
    fig, axes = plt.subplots(1, len(movements), figsize=(5 * len(movements), 5))
    for ax, mv in zip(np.atleast_1d(axes), movements, strict=True):
        for c in cfgs:
            if c["movement"] != mv:
                continue
            sel = [d for d in ids if d["movement"] == mv and d["position"] == c["position"]
                   and d["scans"] == c["scans"] and d["orientation"] == c["orientation_deg"]]
            if len(sel) < 3:
                continue
            E = np.array([_pallet_frame_error(d) for d in sel])[:, :2]
            C = np.cov(E.T) + 1e-12 * np.eye(2)
            pts = ellipse_points(E.mean(axis=0) * mag, C * mag**2) + np.array(c["laser_xy"])
            ax.plot(pts[:, 0], pts[:, 1], color=COLOURS[c["scans"]], lw=0.8)
        ax.plot([0, 0], [-0.4, 0.4], "k-", lw=3)
        ax.set_title(f"{mv}: 95 % ellipses ×{mag:.0f} (red 1, green 3, blue 5 scans)")
        ax.set_xlabel("x [m] (pallet frame)")
        ax.set_ylabel("y [m]")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    p = out / "laser_ellipses.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    # 2. success and efficiency maps (Fig. 3.56, 3.57)
    for key, title, fname in (("identification_ratio", "identification ratio", "laser_success.png"),
                              ("efficiency", "efficiency", "laser_efficiency.png")):
        fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
        for ax, n in zip(axes, (1, 3, 5), strict=True):
            xs, ys, vs = [], [], []
            for c in cfgs:
                if c["scans"] != n:
                    continue
                o = np.deg2rad(c["orientation_deg"])
                xs.append(c["laser_xy"][0] + 0.08 * np.cos(o + np.pi / 2) * 0)
                ys.append(c["laser_xy"][1] + 0.05 * c["orientation_deg"] / 15.0)
                vs.append(c[key])
            sc = ax.scatter(xs, ys, c=vs, cmap="RdYlGn", vmin=0.8, vmax=1.0, s=30)
            ax.plot([0, 0], [-0.4, 0.4], "k-", lw=3)
            ax.set_title(f"{title}, {n} scan(s) (orientations stacked in y)")
            ax.set_aspect("equal")
            ax.grid(alpha=0.3)
        fig.colorbar(sc, ax=axes, shrink=0.8)
        p = out / fname
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    # 3. repeatability (Fig. 3.51–3.52)
    rep = res["repeatability"]
    if rep.get("poses") and len(rep["poses"]) > 3:
        P = np.array(rep["poses"])
        fig, axes = plt.subplots(1, 4, figsize=(18, 4))
        axes[0].scatter(P[:, 0], P[:, 1], s=3)
        el = ellipse_points(P[:, :2].mean(axis=0), np.cov(P[:, :2].T))
        axes[0].plot(el[:, 0], el[:, 1], "r-", label="95 % of the spread")
        axes[0].plot(*rep["truth"][:2], "k+", ms=12, label="truth")
        axes[0].set_aspect("equal")
        axes[0].legend()
        axes[0].set_title(f"{len(P)} identifications, x–y [m]")
        for ax, k, name in zip(axes[1:], range(3), ("x [m]", "y [m]", "θ [rad]"), strict=True):
            ax.hist(P[:, k], bins=30)
            ax.axvline(rep["truth"][k], color="k")
            ax.set_title(f"{name}: σ = {P[:, k].std(ddof=1):.4f}")
        fig.tight_layout()
        p = out / "laser_repeatability.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    # 4. NEES histogram against χ²(3)
    from scipy import stats

    nt = res["nees_test"]
    nc = res["nees_campaign"]
    fig, ax = plt.subplots(figsize=(6, 4))
    for d, lab, col in ((nc, "campaign", "tab:blue"), (nt, "random poses", "tab:orange")):
        if d.get("n"):
            v = np.clip(np.array(d["nees"]), 0, 20)
            ax.hist(v, bins=60, range=(0, 20), density=True, alpha=0.5, color=col,
                    label=f"{lab}: mean {d['nees_mean']:.2f} (n={d['n']})")
    x = np.linspace(0, 20, 200)
    ax.plot(x, stats.chi2.pdf(x, 3), "k-", label="χ²(3)")
    ax.axvline(chi2_k2(0.95, 3), color="k", ls="--", lw=0.8)
    ax.legend()
    ax.set_xlabel("NEES")
    ax.set_title("NEES of the reported covariance vs ground truth")
    fig.tight_layout()
    p = out / "laser_nees.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths
