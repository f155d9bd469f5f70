"""``eqrl viz trajectory``: per-state schedules in Rerun (paper Figures 1 and 5).

Timelines ``frame`` (sequence) and ``time`` (duration, frame / fps). Under one root per method (``viz/layout.py``
lays them out):
    schedule/{K, C}                                    scalars at every query t_j
    difficulty/{s, q_std}                              scalars at every query
    budget/{nfe_running, lower, upper, success}        running ΣK/ΣC against the band; success per frame
    queries                                            text log "t K C L s q_std" at every query
    actions/{executed, expert}/dim{i}                  scalars;  plan/dim{i} each query's planned chunk
    world/{ee_path, ee, object, goal}                  3D, the path coloured by difficulty s(o)
    camera/<name>                                      images: the dataset's frames, or a sim episode replayed
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import polars as pl

from eqrl_offline.errors import EqrlError, EqrlFault
from eqrl_offline.viz.layout import blueprint, root_of, series_styles

METAWORLD_LAYOUT = {"ee": slice(0, 3), "object": slice(4, 7), "goal": slice(36, 39)}
JPEG_QUALITY = 85


@dataclass
class Trace:
    """One episode of one method, as viz needs it (from an eval log, a store + adaptor, or a dataset)."""

    method: str
    fps: float
    states: np.ndarray  # (T, S)
    actions: np.ndarray  # (T, A) executed
    expert: np.ndarray | None = None  # (T, A)
    success: np.ndarray | None = None  # (T,)
    queries: list[dict] = field(default_factory=list)  # t, K, C, L, s, q_std, plan (H, A)
    images: dict[str, dict[int, np.ndarray]] = field(default_factory=dict)  # camera -> {t: HxWx3 uint8}
    band: tuple[float, float] | None = None  # the adaptor's budget band on NFE, when it has one
    seed: int | None = None  # a sim episode's env seed, simulator and task, for a replay of its frames
    sim: str | None = None
    task: str | None = None
    env_info: dict | None = None  # a LeRobot env's observation type and row layout (eval's info["lerobot_env"])


def colour(s: float) -> list[int]:
    """s ∈ [−1, 1] -> blue (easy) .. red (hard)."""
    u = (float(np.clip(s, -1, 1)) + 1) / 2
    return [int(255 * u), 60, int(255 * (1 - u))]


def difficulty_per_frame(trace: Trace) -> np.ndarray:
    s = np.zeros(len(trace.states))
    for q in trace.queries:
        s[q["t"]:q["t"] + max(q["L"], 1)] = q["s"]
    return s


def _log_query(rec, root: str, t: int, q: dict, nfe_running: float, action_dim: int) -> None:
    import rerun as rr

    rr.log(f"{root}/schedule/K", rr.Scalars(q["K"]), recording=rec)
    rr.log(f"{root}/schedule/C", rr.Scalars(q["C"]), recording=rec)
    rr.log(f"{root}/difficulty/s", rr.Scalars(q["s"]), recording=rec)
    rr.log(f"{root}/difficulty/q_std", rr.Scalars(q["q_std"]), recording=rec)
    rr.log(f"{root}/budget/nfe_running", rr.Scalars(nfe_running), recording=rec)
    rr.log(f"{root}/queries", rr.TextLog(f"t={t} K={q['K']} C={q['C']} L={q['L']} s={q['s']:+.2f} "
                                          f"q_std={q['q_std']:.3g}"), recording=rec)
    plan = np.asarray(q["plan"]).reshape(-1, action_dim)[: max(q["C"], 1)]
    for i in range(plan.shape[1]):
        pts = np.stack([t + np.arange(len(plan)), plan[:, i]], -1)
        rr.log(f"{root}/plan/dim{i}", rr.LineStrips2D([pts], colors=[colour(q["s"])]), recording=rec)


def log_trace(rec, trace: Trace, root: str, ee_slice: slice | None, layout: dict | None) -> None:
    import rerun as rr

    skip = (("budget/lower", "budget/upper") if trace.band is None else ()) + (("budget/success",) if trace.success is None else ())
    for path, parts in series_styles(root, skip):
        rr.log(path, *parts, static=True, recording=rec)
    T = len(trace.states)
    s_frame = difficulty_per_frame(trace)
    q_at = {q["t"]: q for q in trace.queries}
    sum_k = sum_c = 0
    for t in range(T):
        rr.set_time("frame", sequence=t, recording=rec)
        rr.set_time("time", duration=t / trace.fps, recording=rec)
        if trace.band is not None and t in (0, T - 1):  # the band as two flat lines over the episode
            rr.log(f"{root}/budget/lower", rr.Scalars(trace.band[0]), recording=rec)
            rr.log(f"{root}/budget/upper", rr.Scalars(trace.band[1]), recording=rec)
        if t in q_at:
            q = q_at[t]
            sum_k += q.get("nfe", q["K"])  # N·K for a multi-sample peer
            sum_c += q["C"]
            _log_query(rec, root, t, q, sum_k / max(sum_c, 1), trace.actions.shape[1])
        elif t == T - 1 and sum_c:  # the running NFE holds to the episode's end
            rr.log(f"{root}/budget/nfe_running", rr.Scalars(sum_k / sum_c), recording=rec)
        for i, v in enumerate(trace.actions[t]):
            rr.log(f"{root}/actions/executed/dim{i}", rr.Scalars(float(v)), recording=rec)
        if trace.expert is not None:
            for i, v in enumerate(trace.expert[t]):
                rr.log(f"{root}/actions/expert/dim{i}", rr.Scalars(float(v)), recording=rec)
        if trace.success is not None:
            rr.log(f"{root}/budget/success", rr.Scalars(float(trace.success[t])), recording=rec)
        if ee_slice is not None:
            rr.log(f"{root}/world/ee", rr.Points3D([trace.states[t, ee_slice]], colors=[colour(s_frame[t])], radii=0.01), recording=rec)
            for name, sl in (layout or {}).items():
                if name != "ee" and trace.states.shape[1] >= sl.stop:
                    rr.log(f"{root}/world/{name}", rr.Points3D([trace.states[t, sl]], radii=0.015), recording=rec)
        for cam, frames in trace.images.items():
            if t in frames:
                rr.log(f"{root}/camera/{cam}", rr.Image(frames[t]).compress(jpeg_quality=JPEG_QUALITY), recording=rec)
    if ee_slice is not None and T > 1:
        path = trace.states[:, ee_slice]
        segs = [path[i:i + 2] for i in range(T - 1)]
        rr.log(f"{root}/world/ee_path", rr.LineStrips3D(segs, colors=[colour(s) for s in s_frame[:-1]]), static=True,
               recording=rec)


def write_recording(traces: list[Trace], out: Path, ee_slice: slice | None = METAWORLD_LAYOUT["ee"],
                    layout: dict | None = METAWORLD_LAYOUT, spawn: bool = False, serve: bool = False) -> Path:
    """Log each trace under its own root (the methods side by side on one time line) and save ``out`` (.rrd)."""
    import rerun as rr

    if not traces:
        raise EqrlError("--method", "nothing to record")
    rec = rr.RecordingStream("eqrl-viz")
    roots = [root_of(t.method) for t in traces]
    if len(set(roots)) < len(roots):
        raise EqrlError("--method", f"methods {', '.join(t.method for t in traces)} share an entity path; give each "
                                    "a distinct name")
    for trace, root in zip(traces, roots, strict=True):
        sl = ee_slice if ee_slice is not None and trace.states.shape[1] >= ee_slice.stop else None
        log_trace(rec, trace, root, sl, layout)
    bp = blueprint(roots, [t.method for t in traces], frames=max(len(t.states) for t in traces), fps=traces[0].fps)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    rec.save(tmp, default_blueprint=bp)
    rec.flush()
    tmp.replace(out)
    if spawn:
        rec.spawn(default_blueprint=bp)
    if serve:
        rec.serve_grpc()
    return out


# ---- sources -----------------------------------------------------------------------------------------
def traces_from_eval(path: Path, episode: int, methods: list[str] | None) -> list[Trace]:
    from eqrl_offline.sim.eval_io import read_eval_log
    from eqrl_offline.sim.metaworld_env import CONTROL_HZ

    summary, queries, steps = read_eval_log(path)
    names = methods or list(summary["methods"])
    bands = summary.get("info", {}).get("budget_bands", {})
    out = []
    for m in names:
        if m not in summary["methods"]:
            raise EqrlError("--method", f"method {m!r} not in {path}; it has {', '.join(summary['methods'])}")
        st = steps.filter((pl.col("method") == m) & (pl.col("episode") == episode)).sort("t")
        q = queries.filter((pl.col("method") == m) & (pl.col("episode") == episode)).sort("t")
        if st.height == 0:
            raise EqrlError("--episode", f"episode {episode} of {m!r} has no step log in {path} (was it run with --no-steps?)")
        out.append(Trace(method=m, fps=float(summary.get("info", {}).get("control_hz", CONTROL_HZ)), states=np.array(st["obs"].to_list(), np.float32),
                         actions=np.array(st["action"].to_list(), np.float32),
                         success=st["success"].cast(pl.Float64).to_numpy(), queries=q.to_dicts(),
                         band=tuple(bands[m]) if m in bands else None, seed=int(st["seed"][0]),
                         sim=summary.get("sim", "metaworld"), task=summary["task"],
                         env_info=summary.get("info", {}).get("lerobot_env")))
    return out


def add_replayed_frames(traces: list[Trace], size: int, every: int, on_step=None) -> list[str]:
    """Render each sim trace's scene camera by replaying its episode (``viz/replay.py``); a line for each trace whose
    frames could not be made, or stop early."""
    from eqrl_offline.viz.replay import DEFAULT_CAMERA, replay_frames, replay_lerobot_frames, replayable

    notes = []
    for tr in traces:
        if not replayable(tr.sim):
            return [f"no frames: replaying a {tr.sim} episode is not supported (Meta-World and LeRobot's envs only)"]
    for tr in traces:
        if tr.sim == "lerobot":
            tr.images["env"], why = replay_lerobot_frames(tr.task, tr.env_info or {}, tr.seed, tr.states, tr.actions,
                                                          every, on_step=on_step)
        else:
            tr.images[DEFAULT_CAMERA], why = replay_frames(tr.task, tr.seed, tr.states, tr.actions, size, every,
                                                           on_step=on_step)
        if why:
            notes.append(f"{tr.method}: {why}")
    return notes


def trace_from_store(store_path: Path, episode: int, adaptor: Path | None, sampler_path: Path | None,
                     source_name: str | None = None, raw_units: bool = False) -> Trace:
    """The adaptor's choices along an expert episode (no sim): the elastic loop on an env that replays the expert's
    states (``sim.elastic_loop.ExpertReplayEnv``), querying at t_j and jumping by L."""
    from eqrl_offline.data.store import Store

    store = Store(store_path)
    ep = store.episodes.filter(pl.col("episode_index") == episode)
    if ep.height == 0:
        have = store.episodes["episode_index"].to_list()
        span = f"episodes {have[0]}..{have[-1]}" if have else "no episodes"
        raise EqrlError("--episode", f"episode {episode} is not in {source_name or store_path}; it has {span}")
    rows = store.episode_rows(episode)
    states, expert = store.states()[rows.start:rows.stop], store.actions()[rows.start:rows.stop]
    images = _store_images(store, rows)
    if adaptor is None:
        return Trace("dataset", store.fps, states, expert, expert=expert, images=images)
    if sampler_path is None:
        raise EqrlError("--sampler", "offline schedules need --sampler DIR beside --adaptor DIR")
    from eqrl_offline.eqrl.policy import load_adaptor_scheduler
    from eqrl_offline.sampler import load_sampler
    from eqrl_offline.sim.elastic_loop import ExpertReplayEnv, run_episodes

    sampler = load_sampler(sampler_path, raw_units=raw_units)
    store.check_inputs(sampler.input_spec, obs_parts=getattr(sampler, "obs_parts", None))
    from eqrl_offline.eqrl.policy_io import adaptor_band

    sched = load_adaptor_scheduler(adaptor, sampler, name=Path(adaptor).name)

    def inputs(t: int):
        return store.inputs(np.array([rows.start + t]), sampler.input_spec)

    (res,) = run_episodes(lambda: ExpertReplayEnv(states, inputs), lambda env, seed: env.reset(), sampler, sched,
                          [[(episode, episode)]], max_steps=len(states))
    executed = np.array([s["action"] for s in res.steps], np.float32).reshape(-1, expert.shape[1])
    queries = [{k: q[k] for k in ("t", "K", "C", "L", "s", "q_std", "plan")} for q in res.queries]
    return Trace(Path(adaptor).name, store.fps, states, executed, expert=expert, queries=queries, images=images,
                 band=adaptor_band(adaptor))


def _store_images(store, rows: range) -> dict[str, dict[int, np.ndarray]]:
    """The store's camera frames (embedded or video) of these rows, (H, W, 3) each, by camera name; none when the
    source videos are gone (the recording then shows the states alone)."""
    rows_ = np.arange(rows.start, rows.stop)
    try:
        return {k.split(".")[-1]: dict(enumerate(store.frames_of(k, rows_).transpose(0, 2, 3, 1))) for k in store.media}
    except EqrlFault:
        raise  # a video this user may not read, or one gone mid-read: a fault, not a store without frames
    except EqrlError:
        return {}


def traces_from_dataset(root: Path, episode: int) -> Trace:
    """A LeRobot dataset's episode, through a temporary store that is removed afterwards."""
    import tempfile

    from eqrl_offline.data.store import ingest

    with tempfile.TemporaryDirectory(prefix="eqrl-viz-") as tmp:
        ingest(root, Path(tmp) / "store")
        return trace_from_store(Path(tmp) / "store", episode, None, None, source_name=str(root))
