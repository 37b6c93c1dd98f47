"""Report figures from saved per-query arrays: PR curves per protocol (Fig. 6), AUC bars (Fig. 7)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ..result import Result
from .grid import order_protocols, order_rows

log = logging.getLogger(__name__)

_DPI = 90


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _pooled(runs: list[Result], label: str, protocol: str) -> dict[str, np.ndarray] | None:
    from .collect import row_label

    sel = [r for r in runs if row_label(r.info) == label and r.info["protocol"] == protocol and r.arrays]
    if not sel:
        return None
    keys = ("score", "correct", "has_true_match")
    # queries with no candidate reference are left out, as in the metrics
    keep = [np.asarray(r.arrays["pred_ref"]) >= 0 if "pred_ref" in r.arrays else slice(None) for r in sel]
    return {k: np.concatenate([np.asarray(r.arrays[k])[m] for r, m in zip(sel, keep)]) for k in keys}


def pr_curves(runs: list[Result], out_dir: Path, simulated: bool,
              protocols: list[str] | None = None) -> list[tuple[str, str]]:
    """One PNG per protocol (of `protocols`, default all) with every row's PR curve (paper
    convention, seeds pooled); the upper bound in black in every panel."""
    from ..metrics import pr_curve

    plt = _pyplot()
    from .collect import ORACLE_LABEL, row_label

    labels = order_rows([row_label(r.info) for r in runs])
    matchers = list(dict.fromkeys(label.partition(" · ")[2] for label in labels if label != ORACLE_LABEL))
    protos = order_protocols([r.info["protocol"] for r in runs if protocols is None or r.info["protocol"] in protocols])
    extra = ((", dotted: rotation search" if any(" K=" in lb for lb in labels) else "")
             + (", black: the upper bound from true poses" if ORACLE_LABEL in labels else ""))
    made = []
    for p in protos:
        fig, axes = plt.subplots(1, len(matchers), figsize=(4.2 * len(matchers), 3.8), dpi=_DPI, squeeze=False)
        for ax, m in zip(axes[0], matchers):
            for label in labels:
                if label.partition(" · ")[2] != m and label != ORACLE_LABEL:
                    continue
                a = _pooled(runs, label, p)
                if a is None:
                    continue
                prec, rec, _ = pr_curve(a["score"], a["correct"], a["has_true_match"])
                d = label.partition(" · ")[0]
                if label == ORACLE_LABEL:
                    ax.plot(rec, prec, label=d, lw=1.4, color="black", ls=(0, (4, 2)))
                    continue
                ax.plot(rec, prec, label=d, lw=1.4, ls="--" if "(untrained)" in d else ":" if " K=" in d else "-")
            ax.set(xlim=(0, 1), ylim=(0, 1.02), xlabel="recall", ylabel="precision",
                   title=f"{p}, {m}" + (" (SIMULATED)" if simulated else ""))
            ax.grid(alpha=0.3)
            ax.legend(fontsize=6, loc="lower left")
        fig.tight_layout()
        name = f"pr_{p}.png"
        fig.savefig(out_dir / name)
        plt.close(fig)
        made.append((f"PR curves under {p}, every descriptor, one panel per matcher, seeds pooled "
                     "(as the paper's Fig. 6; dashed: untrained controls" + extra + ")", name))
    return made


def auc_bars(agg, out_dir: Path, simulated: bool) -> list[tuple[str, str]]:
    """Grouped bars of ROC AUC per protocol and descriptor with std error bars (Fig. 7)."""
    plt = _pyplot()
    descs = order_rows(list(agg["descriptor"]))
    protos = order_protocols(list(agg["protocol"]))
    idx = {(r.descriptor, r.protocol): r for r in agg.itertuples()}
    fig, ax = plt.subplots(figsize=(max(6, 0.35 * len(protos) * len(descs) + 2), 4.2), dpi=_DPI)
    w = 0.8 / max(1, len(descs))
    x = np.arange(len(protos))
    for k, d in enumerate(descs):
        vals = [getattr(idx[(d, p)], "roc_auc_mean") if (d, p) in idx else np.nan for p in protos]
        errs = [np.nan_to_num(getattr(idx[(d, p)], "roc_auc_std")) if (d, p) in idx else 0 for p in protos]
        ax.bar(x + (k - (len(descs) - 1) / 2) * w, vals, w, yerr=errs, label=d, capsize=2)
    ax.set_xticks(x, protos, fontsize=8)
    ax.set(ylim=(0, 1), ylabel="ROC AUC", title="ROC AUC" + (" (SIMULATED)" if simulated else ""))
    ax.legend(fontsize=6, ncol=min(4, len(descs)), loc="upper center", bbox_to_anchor=(0.5, -0.12))
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(out_dir / "auc.png")
    plt.close(fig)
    return [("ROC AUC per protocol and descriptor, mean ± std over seeds (as the paper's Fig. 7)", "auc.png")]
