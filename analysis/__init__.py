"""fleetbench analysis: reads run directories only and regenerates tables, figures and REPORT.md.

    from analysis import regenerate
    regenerate("runs/quick", "paper_figures")
"""

from pathlib import Path

from .figures import make_figures
from .report import write_report
from .runs import Run, read_runs

__all__ = ["regenerate", "read_runs", "Run", "make_figures", "write_report"]


#: Where ``fleetbench testbed compare`` writes the deployment data by default (committed).
DEPLOY_DATA = Path("results") / "deploy.json"


def regenerate(runs_dir, out_dir="paper_figures", profile: str | None = None, deploy: str | Path | None = DEPLOY_DATA,
               strict: bool = False) -> dict:
    """Tables, figures and REPORT.md from run directories; the Figure 8 / Table 9 analogues from
    the deployment data file where it exists. Unreadable runs are warned about on stderr and listed
    in REPORT.md's provenance section (``strict``: an error instead)."""
    skipped: list = []
    runs = read_runs(runs_dir, strict=strict, skipped_out=skipped)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figs = make_figures(runs, out)
    report = write_report(runs, out, profile, skipped=skipped, root=Path(runs_dir))
    deployed = None
    if deploy is not None and Path(deploy).is_file():
        from .deploy import make_deploy_outputs, read_compare

        deployed = make_deploy_outputs(read_compare(deploy), out)
    return {"runs": len(runs), "skipped": len(skipped), "figures": len(figs), "report": str(report), "out": str(out),
            "deploy": str(deploy) if deployed else None}
