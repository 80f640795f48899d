"""fleetbench analysis: reads run directories only and regenerates tables, figures and REPORT.md.

    from analysis import regenerate
    regenerate("runs/quick", "paper_figures")
"""

from pathlib import Path

from .figures import make_figures
from .report import write_report
from .runs import Run, read_runs

__all__ = ["regenerate", "read_runs", "Run", "make_figures", "write_report"]


def regenerate(runs_dir, out_dir="paper_figures", profile: str | None = None) -> dict:
    runs = read_runs(runs_dir)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figs = make_figures(runs, out)
    report = write_report(runs, out, profile)
    return {"runs": len(runs), "figures": len(figs), "report": str(report), "out": str(out)}
