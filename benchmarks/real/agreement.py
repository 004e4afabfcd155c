"""Compare two labelling passes frame by frame, over every CholecT50 frame.

    python benchmarks/real/agreement.py PASS1.csv PASS2.csv [--out disagreements.csv]

Prints the frames labelled anomalous by each pass, the frames where the passes agree
(both normal, or both the same type), where they differ in anomalous against normal, and
where both call the frame anomalous with different types; Cohen's kappa on
anomalous-or-not. ``--out`` lists every disagreeing frame with both labels, for settling.

    python benchmarks/real/agreement.py PASS1.csv PASS2.csv --settled SETTLED.csv \
        --write benchmarks/real/anomalies.csv

``--settled`` (video,frame,label,reason: one row per disagreeing frame) settles them; the
labels both passes agree on and the settled ones are written as spans of consecutive frame
numbers (never across a gap) to ``--write``.
"""
from __future__ import annotations

import argparse
import csv
from collections import Counter
from pathlib import Path

HERE = Path(__file__).resolve().parent


def frames() -> list[tuple[str, int]]:
    with open(HERE / "cholect50_frames.csv", newline="") as f:
        return [(r["video"], int(r["frame"])) for r in csv.DictReader(f)]


def per_frame(path: Path, known: list[tuple[str, int]]) -> dict[tuple[str, int], str]:
    labels = {key: "normal" for key in known}
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            for key in known:
                if key[0] == r["video"] and int(r["start_frame"]) <= key[1] <= int(r["end_frame"]):
                    labels[key] = r["type"]
    return labels


def kappa(a: list[bool], b: list[bool]) -> float:
    n = len(a)
    observed = sum(x == y for x, y in zip(a, b)) / n
    pa, pb = sum(a) / n, sum(b) / n
    expected = pa * pb + (1 - pa) * (1 - pb)
    return (observed - expected) / (1 - expected) if expected < 1 else 1.0


def settled_labels(path: Path, rows: list[tuple]) -> dict[tuple[str, int], str]:
    """The settling of every disagreeing frame, each checked to be one of them."""
    disputed = {(v, f) for v, f, *_ in rows}
    out = {}
    with open(path, newline="") as f:
        for line, r in enumerate(csv.DictReader(f), start=2):
            key = (r["video"], int(r["frame"]))
            if key not in disputed:
                raise SystemExit(f"{path}:{line}: {key} is not a frame the passes disagree on")
            out[key] = r["label"]
    missing = sorted(disputed - set(out))
    if missing:
        raise SystemExit(f"{path}: {len(missing)} disagreeing frames not settled, e.g. {missing[:3]}")
    return out


def spans(labels: dict[tuple[str, int], str], known: list[tuple[str, int]]) -> list[tuple]:
    """Runs of consecutive frame numbers of one video with one anomalous type."""
    out: list[list] = []
    for video, frame in known:
        t = labels[(video, frame)]
        if t == "normal":
            continue
        last = out[-1] if out else None
        if last and last[0] == video and last[2] == frame - 1 and last[3] == t:
            last[2] = frame
        else:
            out.append([video, frame, frame, t])
    return [tuple(s) for s in out]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("first", type=Path)
    ap.add_argument("second", type=Path)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--settled", type=Path, default=None)
    ap.add_argument("--write", type=Path, default=None)
    args = ap.parse_args()
    known = frames()
    one, two = per_frame(args.first, known), per_frame(args.second, known)
    kinds = Counter()
    rows = []
    for key in known:
        a, b = one[key], two[key]
        if a == b:
            kinds["agree"] += 1
            continue
        kind = "type" if "normal" not in (a, b) else "anomalous vs normal"
        kinds[kind] += 1
        rows.append((*key, a, b, kind))
    print(f"{len(known)} frames; anomalous: first pass {sum(v != 'normal' for v in one.values())}, "
          f"second pass {sum(v != 'normal' for v in two.values())}")
    print(f"agree {kinds['agree']}; anomalous vs normal {kinds['anomalous vs normal']}; "
          f"both anomalous, other type {kinds['type']}")
    print(f"Cohen's kappa (anomalous or not): "
          f"{kappa([one[k] != 'normal' for k in known], [two[k] != 'normal' for k in known]):.3f}")
    by_type = Counter((a if a != "normal" else b) for _, _, a, b, _ in rows)
    print("disagreements by the type either pass gave:", dict(sorted(by_type.items())))
    if args.out:
        with open(args.out, "w", newline="") as f:
            csv.writer(f).writerows([("video", "frame", "first", "second", "kind"), *rows])
    if args.settled and args.write:
        settled = settled_labels(args.settled, rows)
        to_first = sum(settled[(v, f)] == a for v, f, a, _, _ in rows)
        to_second = sum(settled[(v, f)] == b for v, f, _, b, _ in rows)
        print(f"settled: {to_first} as the first pass had it, {to_second} as the second")
        final = {k: settled.get(k, one[k]) for k in known}
        with open(args.write, "w", newline="") as f:
            csv.writer(f).writerows([("video", "start_frame", "end_frame", "type"),
                                     *spans(final, known)])
        kinds = Counter(v for v in final.values() if v != "normal")
        print(f"-> {args.write}: {sum(kinds.values())} anomalous frames, {dict(sorted(kinds.items()))}")


if __name__ == "__main__":
    main()
