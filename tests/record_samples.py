"""A small valid record (a 0.2 s headless run, projected vision), whole and as the streamed
parts a crash leaves, and the ways to spoil copies of it: the record tests' material."""

import dataclasses
import json
import pathlib
import shutil

import numpy as np

from hvfc_viewer.sim.loop import Loop
from hvfc_viewer.sim.record import RecordStream, record_meta, save_record
from hvfc_viewer.sim.scenario import load_scenario

RUN_S = 0.2  # [s] simulated


@dataclasses.dataclass(frozen=True)
class Sample:
    whole: pathlib.Path  # a whole record (log.npz, log.csv, events.json, frames.csv, ...)
    partial: pathlib.Path  # the same run as stream/ alone (a recording cut short)
    meta: dict
    arrays: dict  # log.npz's arrays but meta
    events: list
    frames: np.ndarray


def make_sample(root: pathlib.Path) -> Sample:
    sc = dataclasses.replace(load_scenario("default"), duration=RUN_S)
    loop = Loop.from_scenario(sc, vision="project")
    try:
        for _ in range(int(round(RUN_S / loop.dt))):
            loop.tick()
        whole = save_record(loop, root / "whole", metrics={"steps": loop.steps})
        stream = RecordStream(root / "partial", record_meta(loop))
        stream.append(loop.log.rows[: loop.log.n], loop.events, loop.frames)
        stream.close()
    finally:
        loop.plant.close()
    with np.load(whole / "log.npz") as z:
        arrays = {k: z[k] for k in z.files if k != "meta"}
        meta = json.loads(str(z["meta"]))
    return Sample(whole, root / "partial", meta, arrays,
                  json.loads((whole / "events.json").read_text()),
                  np.loadtxt(whole / "frames.csv", delimiter=",", skiprows=1, ndmin=2))


def copy_of(folder: pathlib.Path, dest: pathlib.Path) -> pathlib.Path:
    shutil.copytree(folder, dest)
    return dest


def write_npz(folder: pathlib.Path, meta, arrays: dict, meta_text: str | None = None) -> None:
    """log.npz with `meta` (JSON, or `meta_text` as it is) and `arrays` (uncompressed)."""
    text = meta_text if meta_text is not None else json.dumps(meta)
    np.savez(folder / "log.npz", meta=np.array(text), **arrays)


def with_meta(sample: Sample, folder: pathlib.Path, **changes) -> None:
    """log.npz with meta keys changed (a value of DELETE removes the key)."""
    meta = dict(sample.meta)
    for k, v in changes.items():
        if v is DELETE:
            meta.pop(k, None)
        else:
            meta[k] = v
    write_npz(folder, meta, sample.arrays)


def with_arrays(sample: Sample, folder: pathlib.Path, **changes) -> None:
    """log.npz with log fields changed (DELETE removes one)."""
    arrays = dict(sample.arrays)
    for k, v in changes.items():
        if v is DELETE:
            arrays.pop(k)
        else:
            arrays[k] = v
    write_npz(folder, sample.meta, arrays)


def write_events(folder: pathlib.Path, events) -> None:
    (folder / "events.json").write_text(json.dumps(events))


def write_frames(folder: pathlib.Path, rows, header="index,t_exposure,t_delivery,found,u,v"):
    body = "\n".join(",".join(str(x) for x in r) for r in rows)
    (folder / "frames.csv").write_text(header + "\n" + body + "\n")


class _Delete:
    def __repr__(self) -> str:
        return "DELETE"


DELETE = _Delete()
