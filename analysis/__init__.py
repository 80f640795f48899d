"""fleetbench analysis: reads run directories only and regenerates tables, figures and REPORT.md.

    from fleetbench.analysis import regenerate
    regenerate("runs/quick", "paper_figures")
"""

import sys
from pathlib import Path

from .figures import make_figures
from .report import write_report
from .runs import Run, read_runs

__all__ = ["regenerate", "read_runs", "Run", "make_figures", "write_report"]


#: Where ``fleetbench testbed compare`` writes the deployment data by default (committed).
DEPLOY_DATA = Path("results") / "deploy.json"


def regenerate(runs_dir, out_dir="paper_figures", profile: str | None = None, deploy: str | Path | None = DEPLOY_DATA,
               strict: bool = False, finished_only: bool = False, extra=(), scenarios=None) -> dict:
    """Tables, figures and REPORT.md from run directories; the Figure 8 / Table 9 analogues from
    the deployment data file where it exists. Unreadable runs are warned about on stderr and listed
    in REPORT.md's provenance section (``strict``: an error instead). ``finished_only``: see
    :func:`read_runs`. ``extra``: files the caller wrote into ``out_dir`` for this regeneration
    (the A.3 study's figure), listed and not counted as stale. ``scenarios``: only the runs of these
    (one scenario family of a profile that has several).

    REPORT.md lists the figures of this regeneration, not whatever lies in ``out_dir``; output
    files there that this regeneration did not write (an earlier profile's, say) are named in the
    result as ``stale``, never deleted."""
    skipped: list = []
    runs = read_runs(runs_dir, strict=strict, skipped_out=skipped, finished_only=finished_only)
    if scenarios is not None:
        runs = [r for r in runs if r.scenario in scenarios]
    from fleetbench.common import files

    out = Path(out_dir)
    files.make_dirs(out)
    files.remove_stale_temps(out)  # a killed regeneration's half-written figures
    if runs and not any(not r.tag for r in runs):  # side studies only (a sweep's folder, the envelope's)
        return _side_studies(runs, out)
    written = [Path(p).name for p in make_figures(runs, out)] + [Path(p).name for p in extra]
    deployed = None
    if deploy is not None and Path(deploy).is_file():
        from .deploy import make_deploy_outputs, read_compare

        deployed = make_deploy_outputs(read_compare(deploy), out)
        written += [Path(p).name for p in deployed]
    files = write_report(runs, out, profile, skipped=skipped, root=Path(runs_dir),
                         figures=sorted(n for n in written if n.startswith("fig") and n.endswith(".png")))
    written += [p.name for p in files]
    report = files[-1]
    stale = sorted(p.name for p in out.iterdir() if p.is_file() and p.name not in written
                   and p.name.startswith(("fig", "table")) and p.suffix in (".png", ".pdf", ".md", ".csv"))
    if stale:
        print(f"warning: {out} also holds {len(stale)} output file(s) this regeneration did not write "
              f"(from an earlier run?): {', '.join(stale)}", file=sys.stderr)
    return {"runs": len(runs), "skipped": len(skipped), "figures": sum(n.endswith(".png") for n in written),
            "report": str(report), "out": str(out), "deploy": str(deploy) if deployed else None, "stale": stale}


def _side_studies(runs: list, out: Path) -> dict:
    """A folder without the main comparison's runs: the tables its runs support (the penalty
    envelope) and a REPORT.md that says so."""
    from fleetbench.common import atomic_write_text

    from .envelope import envelope_table
    from .tables import write_table

    tables = [t for t in (envelope_table(runs),) if t is not None]
    for t in tables:
        write_table(t, out)
    text = ("# Side studies\n\nThese runs hold no main comparison (every run is a side study's: "
            + ", ".join(sorted({r.tag.split("-")[0] for r in runs})) + f"); {len(runs)} runs.\n\n"
            + "".join(t.markdown() + "\n" for t in tables))
    report = atomic_write_text(out / "REPORT.md", text)
    return {"runs": len(runs), "skipped": 0, "figures": 0, "report": str(report), "out": str(out), "deploy": None,
            "stale": []}
