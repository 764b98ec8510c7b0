"""Regenerate the simulated-vs-thesis tables in docs/experiments.md from a campaign's summary.json.

    python -m smad.experiments.report runs/thesis/summary.json docs/experiments.md

(`smad sim campaign ... --doc docs/experiments.md` does the same right after the run.) Only the
text between the two markers is replaced; everything else in the page is hand-written.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from smad.experiments.thesis import comparison_markdown

BEGIN = "<!-- BEGIN GENERATED: campaign comparison (smad.experiments.report) -->"
END = "<!-- END GENERATED: campaign comparison -->"


def update_doc(doc: Path, summary: Mapping[str, Any]) -> None:
    block = f"{BEGIN}\n{comparison_markdown(summary)}{END}"
    text = doc.read_text() if doc.exists() else f"# Experiments\n\n{BEGIN}\n{END}\n"
    if BEGIN not in text or END not in text:
        text = text.rstrip("\n") + f"\n\n{BEGIN}\n{END}\n"
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    doc.parent.mkdir(parents=True, exist_ok=True)
    doc.write_text(head + block + tail)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("summary", type=Path, help="summary.json of a campaign")
    parser.add_argument("doc", type=Path, help="markdown file to update (docs/experiments.md)")
    args = parser.parse_args(argv)
    update_doc(args.doc, json.loads(args.summary.read_text()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
