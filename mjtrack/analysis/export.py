"""Tables of a run's time series: CSV or Parquet, one file per group.

Each table says what produced it, as the log does: Parquet files carry the
run's metadata (scenario, seed, plant, versions, the scenario text that ran)
under the key ``mjtrack`` of their schema's key/value metadata, and a CSV
directory gets ``provenance.json`` with the same beside its tables.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from ..files import atomic_outputs
from ..sim.results import RunData

__all__ = ["export_tables", "TABLES"]

TABLES = ("uavs", "target", "team", "links")


def provenance(run: RunData) -> dict[str, Any]:
    """What produced the run: its log's metadata (scenario, seed, plant, versions,
    ...), the scenario text that ran, the log it was read from, and how the
    run ended: ``completed``, the ``ticks`` the tables hold (beside
    ``planned_ticks``, the log's ``n_ticks``: the run as its scenario planned it)
    and, for a run that did not complete, ``end_reason`` (a log cut short has no
    end record: its tables stop where the log does)."""
    md = run.header.provenance()  # (typed: the log's metadata is strings, "seed": "3")
    md["planned_ticks"] = md.pop("n_ticks")  # (the log's name for it read as the ticks run: said plainly)
    end = run.end
    reason = None if end.completed else end.reason
    return {
        **md,
        "log": str(run.path) if run.path else None,
        "completed": end.completed,
        "ticks": int(run.t.size),
        "end_reason": reason,
        "scenario_toml": run.header.scenario_toml,
    }


def export_tables(run: RunData, out: Path, fmt: str) -> list[Path]:
    """uavs, target, team and links tables as CSV or Parquet, and estimators
    where the run had shadow estimators (see the module doc for their
    provenance). The set replaces an earlier export's of the same
    format whole (:func:`~mjtrack.files.atomic_outputs`: an export stopped
    halfway left the new uavs and target tables beside the old team and links
    tables and the old provenance)."""
    if fmt not in ("csv", "parquet"):
        raise ValueError(f"--format: {fmt!r}: choose csv or parquet")
    out.mkdir(parents=True, exist_ok=True)
    made = json.dumps(provenance(run), indent=2)
    tables = TABLES + (("estimators",) if run.header.shadows else ())
    paths = [out / f"{table}.{fmt}" for table in tables] + ([out / "provenance.json"] if fmt == "csv" else [])
    with atomic_outputs(paths) as tmps:
        for table, tmp in zip(tables, tmps):
            df = run.frame(table)
            if fmt == "csv":
                df.to_csv(tmp, index=False)
            else:
                import pyarrow as pa
                import pyarrow.parquet as pq

                t = pa.Table.from_pandas(df, preserve_index=False)
                pq.write_table(t.replace_schema_metadata({**(t.schema.metadata or {}), b"mjtrack": made.encode()}), tmp)
        if fmt == "csv":
            tmps[-1].write_text(made + "\n")
    return paths
