"""Reading a recording back (``rerun.chunk.RrdReader``; ``rerun.dataframe`` is gone in 0.41): what a
``.rrd`` holds, also for a file whose writer was killed (no footer)."""
from __future__ import annotations

from pathlib import Path
from typing import Any


def read_back(path: str | Path) -> dict[str, Any]:
    """What an .rrd holds, via ``rerun.chunk.RrdReader`` (works on files without a footer too).

    Returns ``{"path", "application_id", "recording_id", "footer": bool (False: the writer never
    closed the file, e.g. a killed run), "blueprint": bool, "blueprints": n,
    "timelines": [...], "entities": {path: {"rows", "static_rows", "chunks", "timelines"}},
    "texts": {path: last text of a TextDocument/TextLog}, "n_chunks"}``. Entities starting with
    ``__`` (recording properties) are under ``"properties"``.
    """
    import warnings
    from rerun.chunk import RrdReader
    if not Path(path).is_file():
        raise FileNotFoundError(f"no recording at {str(path)!r}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")     # "RRD file has no footer": a run that was killed
        reader = RrdReader(path)
    recs = reader.recordings()
    try:
        footer = bool(recs) and reader.store(store=recs[0]) is not None
    except (RuntimeError, ValueError):
        footer = False
    out: dict[str, Any] = {"path": str(path), "footer": footer, "blueprint": bool(reader.blueprints()),
                           "blueprints": len(reader.blueprints()), "entities": {}, "properties": {},
                           "timelines": [], "texts": {}, "n_chunks": 0}
    if not recs:
        out.update(application_id=None, recording_id=None)
        return out
    out.update(application_id=recs[0].application_id, recording_id=recs[0].recording_id)
    timelines: set[str] = set()
    for chunk in reader.stream(store=recs[0]):
        out["n_chunks"] += 1
        ent = chunk.entity_path.lstrip("/")
        group = out["properties"] if ent.startswith("__") else out["entities"]
        e = group.setdefault(ent, {"rows": 0, "static_rows": 0, "chunks": 0, "timelines": []})
        e["chunks"] += 1
        if chunk.is_static:
            e["static_rows"] += chunk.num_rows
        else:
            e["rows"] += chunk.num_rows
        names = [n for n in chunk.timeline_names if n not in ("log_tick", "log_time")] \
            if hasattr(chunk, "timeline_names") else []
        e["timelines"] = sorted(set(e["timelines"]) | set(names))
        timelines |= set(chunk.timeline_names)
        text = _last_text(chunk)
        if text is not None:
            out["texts"][ent] = text
    out["timelines"] = sorted(timelines)
    return out


def _last_text(chunk) -> str | None:
    batch = chunk.to_record_batch()
    for name in batch.schema.names:
        if name.endswith(":text") and ("TextDocument" in name or "TextLog" in name):
            col = batch.column(name).to_pylist()
            vals = [v for v in col if v]
            if vals:
                v = vals[-1]
                return v[-1] if isinstance(v, list) else v
    return None
