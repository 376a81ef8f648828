"""Writing the denoise outputs: labelled (every point, input order), clean (kept) and noise
(removed), in the input's format, into a locked staging folder published only when the whole run
succeeds (tunnelclean.io.publish). A file bears an output's name only once it is complete."""
from __future__ import annotations

import copy
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from tunnelclean.errors import OutputExistsError
from tunnelclean.io import PointCloud, atomic_path, format_of, write
from tunnelclean.io.common import strict_json
from tunnelclean.io.las import (LEGACY_TO_MODERN_FORMAT, _laz_backend, add_class_lookup,
                                to_modern_format)
from tunnelclean.io.publish import open_stage, publish_stage

__all__ = ["OutputSet", "OUTPUTS", "output_names", "prepare_out_dir", "publish", "previous_outputs",
           "PARTIAL", "add_copc", "write_summary"]

NOISE_DIM = "noise_prob"
#: The denoise outputs, in the order they are written; ``--outputs`` picks any of them.
OUTPUTS = ("labelled", "clean", "noise")
#: The noise_prob extra-bytes description (LAS allows 32 characters).
NOISE_DESCRIPTION = "P(removed: noise/ancillary)"
#: Suffix of an output file still being written: no reader takes it for a point cloud.
PARTIAL = ".partial"


def output_names(input_path: Path, which=OUTPUTS) -> dict[str, str]:
    """``<stem>.labelled.<ext>``, ``<stem>.clean.<ext>``, ``<stem>.noise.<ext>`` (those in
    ``which``): LAS and E57 input give LAZ, other formats keep theirs."""
    p = Path(input_path)
    ext = ".laz" if format_of(p) in ("las", "e57") else p.suffix.lower()
    return {k: f"{p.stem}.{k}{ext}" for k in OUTPUTS if k in which}


def prepare_out_dir(out: Path, overwrite: bool) -> Path:
    """Check and lock the output folder; returns the staging folder outputs are written into
    first (:func:`publish` moves them in, :func:`tunnelclean.io.publish.abandon_stage` or the
    removal of the staging folder gives the folder up)."""

    def refuse_existing(o: Path) -> None:
        if o.exists() and any(o.iterdir()) and not overwrite:
            raise OutputExistsError(f"{o}: output folder exists and is not empty; pass "
                                    "--overwrite or choose another --out")

    return open_stage(out, refuse_existing)


def previous_outputs(out: Path) -> list[str]:
    """The files an earlier denoise run published into ``out`` (its summary.json lists them)."""
    try:
        summary = json.loads((Path(out) / "summary.json").read_text())
        return [*summary.get("outputs", {}).values(), "summary.json"]
    except (OSError, ValueError, AttributeError):
        return []


def publish(stage: Path, out: Path) -> None:
    """Move the finished outputs from the staging folder into ``out`` (summary.json last),
    replacing the outputs of the folder's previous run (of this or another input)."""
    publish_stage(stage, out, previous=previous_outputs(out), marker="summary.json")


class _LasStreams:
    """Chunked LAS/LAZ writers (one per output) sharing one output header: the input's, with
    classification set and the noise_prob extra dimension added."""

    def __init__(self, stage: Path, names: dict, in_header):
        import laspy

        self.laspy = laspy
        self.final = {k: stage / v for k, v in names.items()}
        self.paths = {k: stage / (v + PARTIAL) for k, v in names.items()}
        self.in_header = in_header
        self.out_header = None
        self.writers = None

    def _convert_legacy(self, rec, codes, prob):
        """Point formats 0-5: laspy's conversion to 6-10 (field by field; rare, and slow)."""
        laspy = self.laspy
        las = to_modern_format(laspy.LasData(header=copy.deepcopy(self.in_header), points=rec))
        if NOISE_DIM not in las.point_format.dimension_names:
            las.add_extra_dim(laspy.ExtraBytesParams(
                name=NOISE_DIM, type=np.float32, description=NOISE_DESCRIPTION))
        las.classification = codes
        las[NOISE_DIM] = prob
        return las.header, las.points

    def _convert(self, rec, codes, prob):
        """The chunk's records in the output format, with their labels.

        Formats 6-10 already hold codes above 31, and an added extra dimension goes after the
        record's bytes (LAS stores extra bytes at the end of each record), so each output record
        is the input record's bytes followed by noise_prob: one copy of the raw bytes, instead
        of laspy's field-by-field copy (which took 40 % of the writing time).
        """
        laspy = self.laspy
        if self.in_header.point_format.id in LEGACY_TO_MODERN_FORMAT:
            return self._convert_legacy(rec, codes, prob)
        if self.out_header is None:
            header = copy.deepcopy(self.in_header)
            if NOISE_DIM not in header.point_format.dimension_names:
                header.add_extra_dims([laspy.ExtraBytesParams(
                    name=NOISE_DIM, type=np.float32, description=NOISE_DESCRIPTION)])
            self.out_header = header
        header = self.out_header
        src = np.ascontiguousarray(rec.array)
        dtype = header.point_format.dtype()
        if src.dtype == dtype:
            out = src.copy()
        else:
            width = src.dtype.itemsize
            if dtype.itemsize <= width or dtype.descr[:len(src.dtype.descr)] != src.dtype.descr:
                return self._convert_legacy(rec, codes, prob)     # a layout laspy must convert
            out = np.zeros(len(src), dtype)
            out.view(np.uint8).reshape(len(src), dtype.itemsize)[:, :width] = \
                src.view(np.uint8).reshape(len(src), width)
        out["classification"] = codes
        out[NOISE_DIM] = prob
        return header, laspy.ScaleAwarePointRecord(out, header.point_format, header.scales,
                                                   header.offsets)

    def write(self, rec, codes, keep, prob) -> None:
        header, pts = self._convert(rec, codes, prob)
        if self.writers is None:
            header = copy.deepcopy(header)
            header.point_count = 0
            add_class_lookup(header)
            self.writers = {
                k: self.laspy.open(p, mode="w", header=copy.deepcopy(header),
                                   do_compress=self.final[k].suffix.lower() == ".laz",
                                   laz_backend=_laz_backend())
                for k, p in self.paths.items()}
        for k, w in self.writers.items():
            sel = _selection(k, keep)
            if sel is None:
                w.write_points(pts)
            elif len(sel):
                w.write_points(_rows(pts, sel))

    def close(self) -> None:
        for w in (self.writers or {}).values():
            w.close()
        if self.writers is not None:
            for k, p in self.paths.items():
                os.replace(p, self.final[k])


class _StagedChunks:
    """Non-LAS outputs. The PLY, PCD, text, NPZ and Parquet writers take a whole cloud and cannot
    append, so every chunk is staged and each output is written once, at close. A run's only
    chunk (the in-memory run) is written straight from memory; with more, each goes to a hidden
    file in the staging folder first, so the outputs never hold the input twice in memory."""

    def __init__(self, stage: Path, names: dict):
        self.stage = stage
        self.names = names
        self.pending: tuple | None = None      # the latest chunk, not yet on disk
        self.parts: list[tuple[Path, list[str]]] = []
        self.dir: Path | None = None

    def add(self, cloud: PointCloud, codes, keep, prob) -> None:
        if self.pending is not None:
            self._spill(*self.pending)
        self.pending = (cloud, np.asarray(codes), keep, np.asarray(prob))

    def _spill(self, cloud, codes, keep, prob) -> None:
        if self.dir is None:
            self.dir = Path(tempfile.mkdtemp(prefix=".chunks-", dir=self.stage))
        names = list(cloud.attributes)
        arrays = {"xyz": cloud.xyz, "origin": cloud.origin, "codes": codes, "keep": keep,
                  "prob": prob}
        arrays.update({f"a{i}": np.asarray(cloud.attributes[k]) for i, k in enumerate(names)})
        path = self.dir / f"chunk_{len(self.parts):06d}.npz"
        np.savez(path, **arrays)
        self.parts.append((path, names))
        self.pending = None

    def _assemble(self) -> tuple:
        """The staged chunks as one cloud (in chunk order) with its labels."""
        loaded = []
        for path, names in self.parts:
            # allow_pickle: our own staging file (written above); text columns are object arrays
            with np.load(path, allow_pickle=True) as z:
                loaded.append(({k: z[k] for k in z.files}, names))
        origin = loaded[0][0]["origin"]
        xyz = np.concatenate([d["xyz"] if np.array_equal(d["origin"], origin)
                              else (d["xyz"].astype(np.float64) + d["origin"] - origin)
                              for d, _ in loaded])
        names = loaded[0][1]
        attrs = {k: np.concatenate([d[f"a{i}"] for d, _ in loaded]) for i, k in enumerate(names)}
        cloud = PointCloud(xyz=xyz, origin=origin, attributes=attrs)
        return (cloud, *(np.concatenate([d[k] for d, _ in loaded]) for k in ("codes", "keep", "prob")))

    def close(self) -> None:
        try:
            if self.parts:
                if self.pending is not None:
                    self._spill(*self.pending)
                cloud, codes, keep, prob = self._assemble()
            elif self.pending is not None:
                cloud, codes, keep, prob = self.pending
            else:
                return
            self.pending = None
            for k, name in self.names.items():
                sel = _selection(k, keep)
                part = cloud if sel is None else cloud.subset(sel)
                c, pr = (codes, prob) if sel is None else (codes[sel], prob[sel])
                write(self.stage / name, part, classification=c, extra={NOISE_DIM: pr},
                      **_described(name))
        finally:
            if self.dir is not None:
                shutil.rmtree(self.dir, ignore_errors=True)


def add_copc(out: Path, summary: dict) -> Path:
    """Write ``<stem>.labelled.copc.laz`` (COPC, tunnelclean.io.copc) beside the published
    labelled LAS/LAZ output and list it in summary.json's outputs (``copc``), so the folder's
    next run replaces it with the rest."""
    import laspy

    from tunnelclean.errors import UnsupportedFormatError
    from tunnelclean.io.copc import write_copc

    out = Path(out)
    labelled = out / summary["outputs"]["labelled"]
    if format_of(labelled) != "las":
        raise UnsupportedFormatError(labelled, "COPC is written from a LAS/LAZ labelled output",
                                     "give LAS/LAZ or E57 input for --copc")
    name = f"{labelled.name[:-len(labelled.suffix)]}.copc.laz"
    write_copc(out / name, laspy.read(labelled, laz_backend=_laz_backend()))
    summary["outputs"] = {**summary["outputs"], "copc": name}
    try:
        on_disk = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        on_disk = dict(summary)
    on_disk["outputs"] = {**on_disk.get("outputs", {}), "copc": name}
    with atomic_path(out / "summary.json") as tmp:
        tmp.write_text(strict_json(on_disk))
    return out / name


def _rows(points, sel: np.ndarray):
    """``points[sel]`` for a laspy record: the rows gathered as raw bytes (numpy's fancy indexing
    of a packed structured array is several times slower)."""
    import laspy

    arr = np.ascontiguousarray(points.array)
    raw = arr.view(np.uint8).reshape(len(arr), arr.dtype.itemsize)
    picked = raw[sel].view(arr.dtype).reshape(-1)
    return laspy.ScaleAwarePointRecord(picked, points.point_format, points.scales, points.offsets)


def _selection(output: str, keep: np.ndarray):
    """The rows of a chunk that go to an output: all (None), the kept or the removed ones."""
    if output == "labelled":
        return None
    return np.flatnonzero(keep if output == "clean" else ~keep)


def _described(name: str) -> dict:
    """write()'s keyword giving noise_prob its description, for the formats that carry one."""
    return {"descriptions": {NOISE_DIM: NOISE_DESCRIPTION}} if format_of(name) == "las" else {}


class OutputSet:
    """Collects outputs chunk by chunk (the streamed run and the flow write one chunk at a time)
    or at once (the in-memory run); every format holds all chunks once :meth:`close` returns."""

    def __init__(self, stage: Path, input_path: Path, las_header=None, which=OUTPUTS):
        self.stage = Path(stage)
        self.names = output_names(input_path, which)
        self.las = _LasStreams(self.stage, self.names, las_header) if las_header is not None else None
        self.staged = _StagedChunks(self.stage, self.names)
        self.counts = {"labelled": 0, "clean": 0, "noise": 0}     # points, written or not

    def write_chunk(self, cloud: PointCloud, codes, keep, prob) -> None:
        keep = np.asarray(keep, bool)
        if self.las is not None and cloud.las is not None:
            self.las.write(cloud.las.points, codes, keep, prob)
        else:
            self.staged.add(cloud, codes, keep, prob)
        self.counts["labelled"] += len(codes)
        self.counts["clean"] += int(keep.sum())
        self.counts["noise"] += int((~keep).sum())

    def close(self) -> None:
        """Finish every output file (nothing is complete before this)."""
        if self.las is not None:
            self.las.close()
        self.staged.close()

    def write_summary(self, summary: dict) -> None:
        write_summary(self.stage, summary)


def write_summary(folder: Path, summary: dict) -> None:
    """``summary.json`` of a run into ``folder`` (every route)."""
    with atomic_path(Path(folder) / "summary.json") as tmp:
        tmp.write_text(strict_json(summary))
