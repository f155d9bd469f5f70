"""``eqrl viz trajectory SOURCE --episode N``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import handles_errors, out, progress
from .options import HELP, Force, RawUnits, TrustRemoteCode

AUTO_FRAMES = 600  # about a minute of replay and offscreen rendering on a 2-core machine, at most
viz_app = typer.Typer(no_args_is_help=True, help="Rerun recordings of per-state schedules.")


def _parse_slice(text: str | None) -> slice | None:
    from eqrl_offline.errors import EqrlError

    if text is None:
        return None
    try:
        a, b = (int(v) for v in text.split(":"))
    except ValueError:
        raise EqrlError("--ee-slice", f"{text!r} is not START:STOP, e.g. 0:3") from None
    if b - a != 3:
        raise EqrlError("--ee-slice", f"{text!r} selects {b - a} dims; an end-effector position has 3")
    return slice(a, b)


def _replay(traces, size: int, every: int) -> None:
    """The scene camera of each method's episode, replayed from its env seed, under a progress bar."""
    from eqrl_offline.viz.trajectory import add_replayed_frames

    with progress() as bar:
        task = bar.add_task("frames", total=sum(len(t.states) for t in traces), info=f"{size} px every {every}")
        notes = add_replayed_frames(traces, size, every, on_step=lambda _t: bar.advance(task))
    for note in notes:
        out.print(note)


@viz_app.command("trajectory")
@handles_errors
def trajectory_cmd(
    source: Annotated[Path, typer.Argument(help="an eval output dir, a store (with --adaptor/--sampler), or a LeRobot dataset root")],
    episode: Annotated[int, typer.Option("--episode", help="episode index")] = 0,
    method: Annotated[list[str], typer.Option("--method", help=HELP["--method"])] = [],  # noqa: B006
    adaptor: Annotated[Path, typer.Option("--adaptor", help=HELP["--adaptor"])] = None,
    sampler: Annotated[Path, typer.Option("--sampler", help=HELP["--sampler"])] = None,
    out_file: Annotated[Path, typer.Option("--out", help=HELP["--out"])] = Path("trajectory.rrd"),
    ee_slice: Annotated[str, typer.Option("--ee-slice", help="state dims of the end-effector position, e.g. 0:3")] = None,
    spawn: Annotated[bool, typer.Option("--spawn", help="open the Rerun viewer (needs a display)")] = False,
    force: Force = False,
    raw_units: RawUnits = False,
    trust_remote_code: TrustRemoteCode = False,
    serve: Annotated[bool, typer.Option("--serve", help="serve a web viewer on localhost")] = False,
    camera_size: Annotated[int, typer.Option("--camera-size", help="sim episodes: px of the scene camera's frames, rendered "
                                                               "by replaying the episode; 0 records no frames")] = 160,
    camera_every: Annotated[int, typer.Option("--camera-every", help="sim episodes: render a frame every N env steps "
                                                                  f"(default: every step, or fewer, so that at most "
                                                                  f"{AUTO_FRAMES} frames are rendered in all)")] = None,
) -> None:
    """Write a Rerun recording (the .rrd file --out) of one episode's schedule: K, C, NFE, s(o), actions, 3D path,
    images. --method picks methods of an eval dir by name (repeat to compare); --adaptor with --sampler shows an
    adaptor's offline schedule along a store's episode."""
    from eqrl_offline.errors import EqrlError
    from eqrl_offline.fsutil import check_out
    from eqrl_offline.viz.trajectory import (
        METAWORLD_LAYOUT,
        trace_from_store,
        traces_from_dataset,
        traces_from_eval,
        write_recording,
    )

    if not source.exists():
        raise EqrlError(source, "no such file or directory")
    if out_file.suffix != ".rrd":
        raise EqrlError("--out", f"{out_file}: expected a .rrd file name")
    check_out(out_file, force, kind="file")
    if episode < 0:
        raise EqrlError("--episode", f"{episode}: expected an episode index >= 0")
    if camera_size != 0 and camera_size < 16:
        raise EqrlError("--camera-size", f"{camera_size}: expected 0 (no frames) or a size of at least 16 px")
    if camera_every is not None and camera_every < 1:
        raise EqrlError("--camera-every", f"{camera_every}: expected a number of env steps >= 1")
    if (source / "summary.json").is_file():
        traces = traces_from_eval(source, episode, method or None)
        if camera_size:
            total = sum(len(t.states) for t in traces)
            _replay(traces, camera_size, camera_every or max(1, -(-total // AUTO_FRAMES)))
    elif (source / "manifest.json").is_file():
        traces = [trace_from_store(source, episode, adaptor, sampler, raw_units=raw_units)]
    elif (source / "meta" / "info.json").is_file():
        traces = [traces_from_dataset(source, episode)]
    else:
        raise EqrlError(source, "not an eval dir (summary.json), a store (manifest.json) or a LeRobot dataset (meta/info.json)")
    sl = _parse_slice(ee_slice)
    # Meta-World's state layout (end effector, object, goal) by default; another sim's state has no 3-D positions there
    meta = all(t.sim in (None, "metaworld") for t in traces)
    path = write_recording(traces, out_file, ee_slice=sl or (METAWORLD_LAYOUT["ee"] if meta else None),
                           layout=None if sl or not meta else METAWORLD_LAYOUT, spawn=spawn, serve=serve)
    out.print(f"recording of episode {episode} ({', '.join(t.method for t in traces)}) -> {path}")
