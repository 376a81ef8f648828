"""Flow: watch an inbox folder and emit a Prefect event for each new scan; the inspect
deployment's trigger (prefect.yaml) runs an inspection for it."""
from __future__ import annotations

import json
import time
from pathlib import Path

from prefect import flow, get_run_logger
from prefect.events import emit_event

from tunnelclean_schemas.inspect import WatchParams

__all__ = ["watch_inbox", "SCAN_EVENT"]

SCAN_EVENT = "tunnelclean.scan.arrived"


@flow(name="watch-inbox")
def watch_inbox(params: WatchParams) -> list[str]:
    """Emit ``tunnelclean.scan.arrived`` once per new, settled file; returns the files announced."""
    log = get_run_logger()
    inbox = Path(params.inbox)
    if not inbox.is_dir():
        # a schedule that starts before the first scan's folder exists: nothing to announce,
        # said once per run (not a crash every 5 minutes)
        log.warning("inbox %s does not exist (yet): no scan to announce", inbox.absolute())
        return []
    state = Path(params.state) if params.state else inbox / ".tunnelclean-seen.json"
    seen = set(json.loads(state.read_text())) if state.exists() else set()
    now = time.time()
    new = []
    for pat in params.patterns:
        for f in sorted(inbox.glob(pat)):
            ident = f"{f.resolve()}|{f.stat().st_size}"
            if ident in seen or now - f.stat().st_mtime < params.min_age_s:
                continue
            emit_event(event=SCAN_EVENT,
                       resource={"prefect.resource.id": f"tunnelclean.scan.{f.name}",
                                 "tunnelclean.path": str(f.resolve()),
                                 "tunnelclean.tunnel": params.tunnel})
            seen.add(ident)
            new.append(str(f.resolve()))
            log.info("new scan %s", f)
    tmp = state.with_suffix(".tmp")
    tmp.write_text(json.dumps(sorted(seen)))
    tmp.replace(state)
    return new
