"""Issue 12's planner table from `searchtta bench --json` files (each F.json has its F.csv).

    python docs/data/planners/table.py docs/data/planners/seed4000/*.json [--md OUT.md] [--png OUT.png]
        [--into docs/bench.md]

Rows are grouped by suite, split and budget; within a group every arm is paired with the IS
no-TTA run of the same group on the episodes both flew (by episode index) and the difference
in found % gets a 95 % interval (onboard.bench.paired.mean_ci); a TTA arm of another planner is
also paired with that planner's own no-TTA run ("vs rl: ..."). For avs-gt the path-free bound
(top B+1 cells of the GT map, no path) and the share of the IS-to-bound gap closed are added.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np

from onboard.bench.paired import mean_ci

ORDER = ["lawnmower", "is", "greedy", "lookahead", "rl"]
BEGIN, END = "<!-- planner-table: table.py --into -->", "<!-- /planner-table -->"


def load(path: Path) -> tuple[dict, dict[int, dict]]:
    summary = json.loads(path.read_text())
    rows = {int(r["index"]): r for r in csv.DictReader(path.with_suffix(".csv").open())}
    return summary, rows


def arm_name(s: dict) -> str:
    return s["planner"] + (f" + TTA {s.get('tta_mode')}" if s.get("tta") else "")


def fmt_ci(ci: dict) -> str:
    if ci["mean"] is None:
        return "-"
    return f"{ci['mean']:+.2f} [{ci['ci_low']:+.2f}, {ci['ci_high']:+.2f}]"


def paired_vs(found: dict[int, float], other: dict[int, dict]) -> tuple[dict, int]:
    """Paired found % difference to `other`'s rows on the episodes both flew, and their count."""
    common = sorted(set(found) & set(other))
    return mean_ci([found[i] - 100.0 * float(other[i]["found_frac"]) for i in common]), len(common)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("json", nargs="+", type=Path)
    ap.add_argument("--md", type=Path)
    ap.add_argument("--png", type=Path, help="also draw the paired differences vs IS as a forest plot")
    ap.add_argument(
        "--into", type=Path, help=f"also replace the table between {BEGIN} and {END} in this Markdown file"
    )
    args = ap.parse_args()
    forest: list[tuple[str, str, dict]] = []  # (group, arm, paired CI vs IS)
    groups: dict[tuple, list[tuple[dict, dict[int, dict]]]] = {}
    for p in args.json:
        s, rows = load(p)
        groups.setdefault((s["suite"], s["split"], s["budget"]), []).append((s, rows))
    lines = [
        "| suite | split | B | planner | episodes | found % | vs IS, paired [95 % CI] | bottom 5 % | explored % | "
        "path-free bound | gap closed |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for (suite, split, budget), runs in sorted(groups.items()):
        base = next((r for s, r in runs if s["planner"] == "is" and not s.get("tta")), None)
        runs.sort(key=lambda sr: (ORDER.index(sr[0]["planner"]), bool(sr[0].get("tta"))))
        for s, rows in runs:
            found = {i: 100.0 * float(r["found_frac"]) for i, r in rows.items()}
            mean = float(np.mean(list(found.values())))
            paired = "-"
            bound, gap = "-", "-"
            if base is not None and not (s["planner"] == "is" and not s.get("tta")):
                ci, n = paired_vs(found, base)
                paired = fmt_ci(ci) + (f" (n={n})" if n != len(found) else "")
                forest.append((f"{suite} {split} B={budget}", f"{arm_name(s)} (n={n})", ci))
            if s.get("tta") and s["planner"] != "is":  # TTA's own effect on that planner
                own = next((r for s2, r in runs if s2["planner"] == s["planner"] and not s2.get("tta")), None)
                if own is not None:
                    paired += f"; vs {s['planner']}: {fmt_ci(paired_vs(found, own)[0])}"
            bounds = [float(r["bound_frac"]) for r in rows.values() if r.get("bound_frac")]
            if bounds:
                b = 100.0 * float(np.mean(bounds))
                bound = f"{b:.2f}"
                if base is not None and s["planner"] != "is":
                    common = sorted(set(found) & set(base))
                    is_mean = float(np.mean([100.0 * float(base[i]["found_frac"]) for i in common]))
                    me = float(np.mean([found[i] for i in common]))
                    b_common = 100.0 * float(np.mean([float(rows[i]["bound_frac"]) for i in common]))
                    gap = f"{100.0 * (me - is_mean) / (b_common - is_mean):.0f} %"
            lines.append(
                f"| {suite} | {split} | {budget} | {arm_name(s)} | {len(found)} | {mean:.2f} | {paired} | "
                f"{s['found_pct_bot5']:.2f} | {s['explored_pct']:.2f} | {bound} | {gap} |"
            )
    text = "\n".join(lines)
    print(text)
    if args.md is not None:
        args.md.write_text(text + "\n")
    if args.into is not None:
        replace_between_markers(args.into, text)
    if args.png is not None:
        draw_forest(forest, args.png)


def replace_between_markers(path: Path, table: str) -> None:
    """Put `table` between the BEGIN and END comment lines of `path` (each must occur once)."""
    doc = path.read_text()
    if doc.count(BEGIN) != 1 or doc.count(END) != 1 or doc.index(BEGIN) > doc.index(END):
        raise SystemExit(f"table.py: {path} needs one {BEGIN} line followed by one {END} line")
    head, rest = doc.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    path.write_text(f"{head}{BEGIN}\n{table}\n{END}{tail}")


def draw_forest(rows: list[tuple[str, str, dict]], path: Path) -> None:
    """Each arm's paired found % difference to IS with its 95 % CI, grouped by suite/split/B."""
    import cv2

    rows = [r for r in rows if r[2]["mean"] is not None]
    lo = min(min(r[2]["ci_low"] for r in rows), 0.0)
    hi = max(max(r[2]["ci_high"] for r in rows), 0.0)
    lo, hi = np.floor(lo / 5) * 5, np.ceil(hi / 5) * 5
    left, width, row_h, top = 330, 560, 22, 50
    groups = list(dict.fromkeys(g for g, _, _ in rows))
    height = top + row_h * (len(rows) + len(groups)) + 40
    img = np.full((height, left + width + 70, 3), 255, np.uint8)
    x_of = lambda v: int(left + (v - lo) / (hi - lo) * width)  # noqa: E731
    font = cv2.FONT_HERSHEY_SIMPLEX
    cv2.putText(
        img, "found % vs IS, paired by episode (95 % CI)", (left, 22), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA
    )
    for t in np.arange(lo, hi + 1e-9, 5):
        x = x_of(t)
        cv2.line(img, (x, top - 8), (x, height - 30), (0, 0, 0) if t == 0 else (225, 225, 225), 1)
        cv2.putText(img, f"{t:+.0f}", (x - 12, height - 12), font, 0.4, (80, 80, 80), 1, cv2.LINE_AA)
    y = top
    for g in groups:
        cv2.putText(img, g, (8, y + 4), font, 0.48, (0, 0, 0), 1, cv2.LINE_AA)
        y += row_h
        for _, arm, ci in (r for r in rows if r[0] == g):
            colour = (
                (40, 140, 40)
                if ci["ci_low"] > 0
                else ((40, 40, 200) if ci["ci_high"] < 0 else (120, 120, 120))
            )
            cv2.putText(img, arm, (24, y + 4), font, 0.42, (60, 60, 60), 1, cv2.LINE_AA)
            cv2.line(img, (x_of(ci["ci_low"]), y), (x_of(ci["ci_high"]), y), colour, 2, cv2.LINE_AA)
            cv2.circle(img, (x_of(ci["mean"]), y), 4, colour, -1, cv2.LINE_AA)
            cv2.putText(
                img,
                f"{ci['mean']:+.2f}",
                (x_of(ci["ci_high"]) + 6, y + 4),
                font,
                0.38,
                colour,
                1,
                cv2.LINE_AA,
            )
            y += row_h
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), img)


if __name__ == "__main__":
    main()
