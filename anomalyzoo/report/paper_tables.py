"""report.md: the paper's Table 1 (per type) and Table 2 (confusion), plus the
threshold-free metrics the field expects."""
from __future__ import annotations

from anomalyzoo.report.error_budget import render_budget


def _pct(v) -> str:
    return "n/a" if v is None else f"{100 * v:.1f}"


def _num(v, fmt=".3f") -> str:
    return "n/a" if v is None else format(v, fmt)


def render_report(metrics: dict, title: str) -> str:
    c = metrics["confusion"]
    thr = ", ".join(f"{k}={_num(v, '.4g') if isinstance(v, float) else v}"
                    for k, v in metrics["threshold"].items())
    lines = [
        f"# {title}", "",
        f"Threshold policy: {thr}", "",
        "## Table 1: detection per anomaly type (frame level, %)", "",
        "| type | frames | recall | precision | F1 | AUROC vs normal |",
        "|---|---|---|---|---|---|",
    ]
    for t, m in metrics["per_type"].items():
        lines.append(f"| {t} | {m['frames']} | {_pct(m['recall'])} | {_pct(m['precision'])} "
                     f"| {_pct(m['f1'])} | {_num(m['auroc'])} |")
    lines.append(f"| **all** | {metrics['anomalous_frames']} | {_pct(metrics['recall'])} "
                 f"| {_pct(metrics['precision'])} | {_pct(metrics['f1'])} | {_num(metrics['auroc'])} |")
    lines += [
        "", "## Table 2: confusion matrix (all test frames)", "",
        "| | predicted anomalous | predicted normal |", "|---|---|---|",
        f"| **actual anomalous** | {c['tp']} (TP) | {c['fn']} (FN) |",
        f"| **actual normal** | {c['fp']} (FP) | {c['tn']} (TN) |",
        "", "## Threshold-free metrics", "",
        f"- AUROC (pooled): {_num(metrics['auroc'])}",
        f"- AUROC (mean over videos with both classes): {_num(metrics['auroc_video_mean'])}",
        f"- AUROC after per-video min-max normalisation (offline convention, not deployable): "
        f"{_num(metrics.get('auroc_video_minmax'))}",
        f"- AUPR: {_num(metrics['aupr'])}",
        f"- false-positive rate on normal test frames: {_pct(metrics['false_positive_rate'])}%",
        "",
    ]
    if "error_budget" in metrics:
        lines += ["## Error budget: normal spread between and within videos vs each type's shift",
                  "", "Effect size d = shift / within-video std of the test normals; at |d| < 1 "
                  "a type mostly overlaps the normal frames on this score.", ""]
        lines += render_budget(metrics["error_budget"]) + [""]
    return "\n".join(lines)
