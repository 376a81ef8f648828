"""Flow: one inspection campaign of one tunnel, end to end (:func:`tunnelclean.inspection.
run_inspection`), its steps executed as Prefect tasks: the denoise stages cached under
``<runs>/.cache`` (voxel and inference per tile on the flow's Dask runner), the sections cached
too, then the comparison with the previous epoch, the report and the tunnel's index, with
Prefect artifacts (summary, section table, links to the report and the outputs).

The run's folder, record, reference frame and names are the core's; this module only says how
each step executes and caches. A re-run with only the section spacing changed reuses the cached
inference; the run folder's files are reflinks or copies of the cache's
(:func:`tunnelclean.inspection.place`), never links.
"""
from __future__ import annotations

from pathlib import Path

from prefect import flow, get_run_logger, task
from prefect.artifacts import (create_link_artifact, create_markdown_artifact,
                               create_table_artifact)

from tunnelclean_flows.pipeline import denoise_stages, stage
from tunnelclean_flows.runners import StageSink, deployment_runner, run_here
from tunnelclean_schemas.inspect import InspectParams
from tunnelclean_tasks.cached_stages import bound_cache, cache_limit_bytes
from tunnelclean_tasks.sections import compare_task
from tunnelclean.inspection import (compare_request, find_previous, place, run_inspection,
                                    write_reports)
from tunnelclean.io import resolve_scan
from tunnelclean.report.markdown import section_rows

__all__ = ["inspect_flow", "run_inspect", "find_previous", "resolve_scan", "PrefectSteps"]


def _key(record: dict) -> str:
    return f"{record['tunnel']}-{record['epoch']}".lower().replace("_", "-").replace(".", "-")


@task(name="report")
def report_stage(run_dir: str, record: dict, max_points: int) -> dict:
    """The run's reports (``report.html``, ``report.md``), and Prefect artifacts: summary,
    section table, links to the HTML report and the outputs."""
    run = Path(run_dir)
    rep = write_reports(run, record, max_points)
    page, key = Path(rep["report"]), _key(record)
    try:
        create_link_artifact(page.resolve().as_uri(), link_text=page.name, key=f"report-{key}",
                             description="the inspection report: open it in a browser")
        create_markdown_artifact(rep["markdown"], key=f"inspection-{key}",
                                 description="inspection summary")
        create_table_artifact(section_rows(rep["sections"]), key=f"sections-{key}",
                              description="cross-section fits")
        for kind, name in record["outputs"].items():
            create_link_artifact(f"file://{(run / name).resolve()}", link_text=name,
                                 key=f"{kind}-{key}")
    except Exception as exc:  # artifacts are a courtesy; the files are the product
        get_run_logger().warning("could not create artifacts: %s", exc)
    return {k: rep[k] for k in ("report", "report_md", "sections_summary")}


@task(name="tunnel-index")
def index_stage(tunnel_dir: str) -> str:
    """The tunnel's ``index.html``: every complete run, newest epoch first; a link artifact."""
    from tunnelclean.report.html import write_tunnel_index

    page = write_tunnel_index(tunnel_dir)
    try:
        name = Path(tunnel_dir).name.lower().replace("_", "-").replace(".", "-")
        create_link_artifact(page.resolve().as_uri(), link_text=f"{Path(tunnel_dir).name}/"
                             f"{page.name}", key=f"index-{name}",
                             description="every inspection of this tunnel")
    except Exception as exc:  # a courtesy, as in report_stage
        get_run_logger().warning("could not create the index artifact: %s", exc)
    return str(page)


class PrefectSteps:
    """The inspection's steps as Prefect tasks, cached under ``<runs>/.cache``
    (:class:`tunnelclean.inspection.InspectionSteps`)."""

    engine = "prefect"

    def __init__(self, params: InspectParams):
        self.cache = Path(params.runs) / ".cache"
        self.refresh = list(params.refresh)
        self.log = get_run_logger()

    def denoise(self, request, run, progress):
        from prefect.artifacts import create_progress_artifact, update_progress_artifact

        try:
            progress_id = create_progress_artifact(0.0, description="tiles segmented")
        except Exception:
            progress_id = None

        def on_event(event):
            progress(event)
            if progress_id is not None and event.stage == "inference" and event.total:
                try:
                    update_progress_artifact(progress_id, 100.0 * event.done / event.total)
                except Exception:
                    pass

        return denoise_stages(request, self.cache, self.refresh, progress=on_event)

    def place(self, src, dst):
        place(src, dst)

    def sections(self, request, run):
        folder = str(self.cache / "sections" / request.key)
        return stage("sections", self.refresh, folder)(request.key, folder,
                                                       {**request.params, "run_id": request.key})

    def compare(self, old, new, out, threshold, fit):
        return compare_task(compare_request(old, new, out, threshold, fit))

    def report(self, run, record, max_points):
        return report_stage(str(run), record, max_points)

    def index(self, tunnel_dir):
        return Path(index_stage(str(tunnel_dir)))

    def done(self, run):
        pass


@flow(name="inspect", task_runner=deployment_runner())
def inspect_flow(params: InspectParams) -> dict:
    """Run one inspection; returns the run's result (the full record is ``run.json`` in the run
    folder)."""
    cache_limit_bytes()         # a bad $TUNNELCLEAN_CACHE_MAX_GB: refused before any work
    steps = PrefectSteps(params)
    result = run_inspection(params, steps, STAGES.fn)
    bound_cache(steps.cache)                # the cache's size limit, after the run
    return result


#: Where this process's inspection reports its stages.
STAGES = StageSink()


def run_inspect(params: InspectParams, progress=None) -> dict:
    """Run the inspect flow here; ``progress`` gets each stage's
    :class:`tunnelclean.denoise.sequence.Progress` events (the denoise stages, then sections,
    compare and report)."""
    return run_here(inspect_flow, params, STAGES, progress)
