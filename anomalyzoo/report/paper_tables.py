"""report.md: the paper's Table 1 (per type) and Table 2 (confusion), plus the
prevalence-free metrics the field expects, P/R/F1 beside the flag-all baseline, and
event-level scores; every number with its bootstrap interval where one was computed."""
from __future__ import annotations

from anomalyzoo.report.error_budget import render_budget


def _pct(v) -> str:
    return "n/a" if v is None else f"{100 * v:.1f}"


def _num(v, fmt=".3f") -> str:
    return "n/a" if v is None else format(v, fmt)


def _interval(point, ci, show=_num) -> str:
    """``0.812 [0.740, 0.870]``: a value and, when computed, its interval."""
    return show(point) if not ci else f"{show(point)} [{show(ci[0])}, {show(ci[1])}]"


def _with_ci(m: dict, key: str, show=_num) -> str:
    return _interval(m.get(key), m.get(f"{key}_ci"), show)


def _tpr(m: dict, level: str) -> str:
    return _interval(m.get("tpr_at_fpr", {}).get(level), m.get("tpr_at_fpr_ci", {}).get(level))


def _scopes(metrics: dict) -> list[tuple[str, dict]]:
    return [*metrics["per_type"].items(), ("**all**", metrics)]


def render_report(metrics: dict, title: str) -> str:
    c = metrics["confusion"]
    thr = ", ".join(f"{k}={_num(v, '.4g') if isinstance(v, float) else v}"
                    for k, v in metrics["threshold"].items())
    lines = [f"# {title}", "", f"Threshold policy: {thr}", ""]
    if "bootstrap" in metrics:
        b = metrics["bootstrap"]
        lines += [f"Intervals in brackets: {100 * b['level']:g} % percentile bootstrap over the "
                  f"{b['videos']} test videos (whole videos resampled, {b['resamples']} resamples, "
                  f"seed {b['seed']}).", ""]
    lines += [
        "## Table 1: detection per anomaly type (frame level, %)", "",
        "| type | frames | recall | precision | F1 | AUROC vs normal |",
        "|---|---|---|---|---|---|",
    ]
    for t, m in metrics["per_type"].items():
        lines.append(f"| {t} | {m['frames']} | {_with_ci(m, 'recall', _pct)} "
                     f"| {_with_ci(m, 'precision', _pct)} | {_with_ci(m, 'f1', _pct)} "
                     f"| {_with_ci(m, 'auroc')} |")
    lines.append(f"| **all** | {metrics['anomalous_frames']} | {_with_ci(metrics, 'recall', _pct)} "
                 f"| {_with_ci(metrics, 'precision', _pct)} | {_with_ci(metrics, 'f1', _pct)} "
                 f"| {_with_ci(metrics, 'auroc')} |")
    lines += [
        "", "## Table 2: confusion matrix (all test frames)", "",
        "| | predicted anomalous | predicted normal |", "|---|---|---|",
        f"| **actual anomalous** | {c['tp']} (TP) | {c['fn']} (FN) |",
        f"| **actual normal** | {c['fp']} (FP) | {c['tn']} (TN) |",
        "", "## Prevalence-free metrics (each type against all normal test frames)", "",
        "| type | AUROC | AUPR | TPR at 1 % FPR | TPR at 5 % FPR |", "|---|---|---|---|---|",
    ]
    lines += [f"| {t} | {_with_ci(m, 'auroc')} | {_with_ci(m, 'aupr')} | {_tpr(m, '0.01')} "
              f"| {_tpr(m, '0.05')} |" for t, m in _scopes(metrics)]
    lines += [
        "", f"- false-positive rate on normal test frames at the fitted threshold: "
        f"{_pct(metrics['false_positive_rate'])}%",
        f"- AUROC (mean over videos with both classes): {_num(metrics['auroc_video_mean'])}",
        f"- AUROC after per-video min-max normalisation (offline convention, not deployable): "
        f"{_num(metrics.get('auroc_video_minmax'))}",
        "", "## P/R/F1 beside flagging every frame (%)", "",
        "Precision and recall depend on the test prevalence; flagging every frame already "
        "scores precision = prevalence and recall 100.", "",
        "| type | prevalence | precision | flag-all | recall | flag-all | F1 | flag-all |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for t, m in _scopes(metrics):
        flag = m.get("flag_all", {})
        lines.append(f"| {t} | {_pct(m.get('prevalence'))} | {_pct(m['precision'])} "
                     f"| {_pct(flag.get('precision'))} | {_pct(m['recall'])} "
                     f"| {_pct(flag.get('recall'))} | {_pct(m['f1'])} | {_pct(flag.get('f1'))} |")
    lines.append("")
    if "events" in metrics:
        lines += _events(metrics["events"])
    if "error_budget" in metrics:
        lines += ["## Error budget: normal spread between and within videos vs each type's shift",
                  "", "Effect size d = shift / within-video std of the test normals; at |d| < 1 "
                  "a type mostly overlaps the normal frames on this score.", ""]
        lines += render_budget(metrics["error_budget"]) + [""]
    return "\n".join(lines)


def _events(ev: dict) -> list[str]:
    lines = ["## Events (the stream's hysteresis)", "",
             f"An event opens after {ev['open_frames']} anomalous frames and closes after "
             f"{ev['close_frames']} normal ones; a span counts as detected when an alarm falls "
             f"inside it. Time: {ev['time_basis']}.", "",
             "| type | spans | detected | recall | delay median (s) | delay p90 (s) |",
             "|---|---|---|---|---|---|"]
    for t, m in [*ev["per_type"].items(), ("**all**", ev)]:
        lines.append(f"| {t} | {m['spans']} | {m['detected']} | {_pct(m['recall'])} "
                     f"| {_num(m['delay_s']['median'], '.2f')} | {_num(m['delay_s']['p90'], '.2f')} |")
    lines += ["", f"- false alarms: {ev['false_alarms']} of {ev['alarms']} events, over "
              f"{_num(ev['normal_hours'], '.3f')} h of normal test video = "
              f"{_num(ev['false_alarms_per_hour'], '.1f')} per hour", ""]
    return lines
