"""Summarise a shipped ablation's run records again: ablation.json, ablation_tables.md and
claims.md in RESULTS_DIR (default benchmarks/results) from RESULTS_DIR/ablation_runs/*.json (and
the diagnosis records ablation.json holds, when it has a diagnosis), with the current summary
and claims code (the records are the data; the tables are derived from them).

    .venv/bin/python scripts/resummarize_ablation.py [RESULTS_DIR]
"""

import sys
from pathlib import Path

from drake_riskview.evaluation.ablation import summarize
from drake_riskview.evaluation.benchmark import read_ablation_runs, write_summary


def main(results_dir: Path) -> None:
    records, shipped = read_ablation_runs(results_dir)
    rows = summarize(records)
    diagnosis = (shipped.get("diagnosis") or {}).get("records")
    write_summary(rows, results_dir, title=shipped["title"], wall_time_s=shipped["wall_time_s"],
                  diagnosis=diagnosis)
    print(f"{len(records)} records -> {len(rows)} cells in {results_dir}"
          + ("" if diagnosis is None else f", {len(diagnosis)} diagnosis records"))


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parent.parent / "benchmarks" / "results")
