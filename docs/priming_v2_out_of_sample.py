"""priming-v2's goals table over several campaigns, one column each (docs/priming-v2.md, "Out of sample").

Every cell comes from a campaign's summary.json (`smad sim campaign ... --out DIR`), whose goals
were judged by smad.experiments.goals on that campaign's own trial rows.

    .venv/bin/python docs/priming_v2_out_of_sample.py "LABEL=DIR" ["LABEL=DIR" ...] \
        [--beside "LABEL=DOC.md:COLUMN" ...] > table.md

--beside adds a column copied from an earlier table: the first markdown table in DOC.md with a
column headed COLUMN, matched row by row on the goal (a previous pass's report, whose campaigns
are not rerun here).
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__, file=sys.stderr)
        return 2
    beside: list[tuple[str, dict[str, str]]] = []
    if "--beside" in argv:
        at = argv.index("--beside")
        extra, argv = argv[at:], argv[:at]
        for flag, item in zip(extra[::2], extra[1::2], strict=True):
            label, sep, ref = item.partition("=")
            doc, sep2, column = ref.rpartition(":")
            if flag != "--beside" or not (sep and sep2):
                print(f"{item!r}: expected --beside LABEL=DOC.md:COLUMN", file=sys.stderr)
                return 2
            beside.append((label, _column(Path(doc), column)))
    columns = []
    for item in argv:
        label, sep, path = item.partition("=")
        if not sep:
            print(f"{item!r}: expected LABEL=DIR", file=sys.stderr)
            return 2
        summary = json.loads((Path(path) / "summary.json").read_text())
        table = summary.get("goals") or {}
        if "priming-v2" not in table:
            print(f"{path}: no priming-v2 goals in summary.json", file=sys.stderr)
            return 1
        columns.append((label, summary, table["priming-v2"]["verdicts"]))
    print("| goal | " + " | ".join([label for label, _, _ in columns] + [label for label, _ in beside]) + " |")
    print("|---|" + "---|" * (len(columns) + len(beside)))
    for i, first in enumerate(columns[0][2]):
        cells = [f"{v[i]['measured']} — {v[i]['verdict']}" for _, _, v in columns]
        cells += [old.get(first["goal"], "(not in that table)") for _, old in beside]
        print(f"| {first['goal']} | " + " | ".join(cells) + " |")
    print()
    for label, summary, _ in columns:
        meta = summary.get("campaign", {})
        print(f"- {label}: `{meta.get('command', '?')}` ({summary.get('trials')} trials, {meta.get('wall_s')} s wall)")
    print()
    print("Setting means of t_AD above 0.15 s: " + "; ".join(
        f"{label}: {_slow_settings(Path(path))}" for label, path in (i.partition("=")[::2] for i in argv)) + ".")
    return 0


def _column(doc: Path, column: str) -> dict[str, str]:
    """goal -> cell of the first markdown table in doc that has a column headed `column`."""
    lines = doc.read_text().splitlines()
    for i, line in enumerate(lines):
        head = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("| goal |") and column in head:
            j = head.index(column)
            out = {}
            for row in lines[i + 2:]:
                if not row.startswith("|"):
                    break
                cells = [c.strip() for c in row.strip().strip("|").split("|")]
                out[cells[0]] = cells[j]
            return out
    raise SystemExit(f"{doc}: no goals table with a column {column!r}")


def _slow_settings(run_dir: Path, goal_s: float = 0.15) -> str:
    tads: dict[str, list[float]] = {}
    with open(run_dir / "trials.csv", newline="") as fh:
        for row in csv.DictReader(fh):
            if row["controller"] == "priming-v2" and row["t_ad_s"] not in ("", "nan"):
                tads.setdefault(row["setting"], []).append(float(row["t_ad_s"]))
    slow = {k: sum(v) / len(v) for k, v in tads.items() if sum(v) / len(v) > goal_s + 1e-9}
    return ", ".join(f"{k} {v:.3f} s" for k, v in sorted(slow.items())) or "none"


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
