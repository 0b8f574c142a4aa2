"""Experiment specs: a TOML file naming grids of ``gcr train`` runs, expanded into cells.

A spec (see ``experiments/paper_cpu.toml``)::

    name = "paper_cpu"
    cpu = true                      # defaults for every grid (any grid key may appear here)
    lockstep = 1.0                  # actor.max_steps_per_update: results independent of load
    [estimate]                      # env steps/s for the printed plan / ETA: TASK[.AGENT][.REWARD]
    pick_cube = 12.0
    "pick_cube.sparse" = 20.0
    [data.pick_cube_1]              # a dataset the experiment collects once (gcr collect options)
    task = "pick_cube"
    expert = 1
    near_miss = 3
    [[grid]]                        # one comparison; cells = tasks x rewards x agents x demos x variants x seeds
    name = "table1"
    tasks = ["pick_cube"]
    rewards = ["gcr", "sparse"]
    agents = ["rlpd"]
    demos = [1, 5]                  # RLPD's demonstrations (learner.num_demos); 0 = none
    seeds = [0, 1]
    env_steps = 10000
    demo_data = "{task}_{demos}"    # a [data] name or a file path; {task} {demos} {embodiment} filled in
    video_data = ["{task}_{demos}"] # the reward's passive videos
    set = ["reward_model.pretrain_steps=300"]
    [grid.variants]                 # named extra settings: one cell per variant (default: none)
    omega1_0 = { set = ["reward_model.omega1=0"], video_data = ["lift_1", "lift_iiwa"] }

A cell is one ordinary ``gcr train`` run folder. Its *settings* are the resolved TrainConfig less
the budget (and less what a machine chooses: ports, file locations); their hash names what the
cell computes, so a spec change that would put two settings into one cell folder is refused,
while raising ``env_steps`` extends the finished runs.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from gcr.config import REMOVED, SAVED_BEFORE
from gcr.errors import GcrError

#: Keys a grid (or the spec's top level, as defaults for every grid) may hold.
GRID_KEYS = {
    "name",
    "tasks",
    "rewards",
    "agents",
    "demos",
    "seeds",
    "env_steps",
    "minutes",
    "demo_data",
    "video_data",
    "set",
    "variants",
    "cpu",
    "lockstep",
    "image_size",
    "cpus",
    "gpus",
    "description",
}
#: ``gcr collect`` options a ``[data.NAME]`` table may hold.
DATA_KEYS = {
    "task",
    "expert",
    "near_miss",
    "random",
    "embodiment",
    "seed",
    "image_size",
    "cameras",
    "path",
    "action_noise",
    "post_success_steps",
    "render_size",
    "crop",
    "geometry",
}
TOP_KEYS = GRID_KEYS | {"estimate", "data", "grid", "startup_s", "results"}
#: Settings that do not change what a cell computes (the budget, what a machine picks).
_VOLATILE = (
    ("budget",),
    ("runtime", "base_port"),
    ("runtime", "host"),
    ("runtime", "bind_host"),
    ("runtime", "keys_dir"),
    ("runtime", "remote_actor"),
    ("dims",),
    ("demos",),
    ("videos",),
    ("reward_model", "init"),
    ("runtime", "log_every_s"),
    ("runtime", "stop_on_failed_role"),
    ("runtime", "rejoin_wait_s"),  # how long a run waits for a dead role: nothing a finished cell computed
    ("actor", "orphan_s"),  # when an actor whose run is gone stops: likewise
    ("actor", "log_fsync_s"),  # how often the actor's logs reach the disk: likewise
)


@dataclass(frozen=True)
class DataSpec:
    """A dataset a cell reads: collected by the experiment (``task`` given) or a file of yours (``path``)."""

    name: str
    task: str | None = None
    expert: int = 0
    near_miss: int = 0
    random: int = 0
    embodiment: str = "panda"
    seed: int = 100
    image_size: int = 48
    cameras: tuple[str, ...] = ("front",)
    action_noise: float = 0.1
    post_success_steps: int | None = 10
    path: str | None = None
    #: The camera crop and render size (gcr.envs.crop) the frames are collected with; a run that
    #: crops its cameras needs videos collected with the same crop.
    render_size: int | None = None
    crop: dict | None = None
    #: What the cameras draw (``env.geometry``); a run with another needs other videos.
    geometry: str = "visual"

    def file(self, data_dir: Path) -> Path:
        return Path(self.path) if self.path else data_dir / f"{self.name}.hdf5"

    @property
    def collected(self) -> bool:
        return self.path is None

    def recipe(self) -> dict:
        """What makes the file (for the cell's settings hash: the same name with another recipe differs)."""
        d = dataclasses.asdict(self)
        d.pop("name")
        for key in ("render_size", "crop"):  # added later: files made without them keep their identity
            if not d[key]:
                d.pop(key)
        if d["geometry"] == "visual":  # likewise
            d.pop("geometry")
        return d


#: The cell fields ``--only`` selects by.
SELECTABLE = ("task", "reward", "agent", "demos", "variant", "seed")


def parse_only(items: list[str] | None) -> dict[str, tuple[str, ...]]:
    """``["reward=gcr,sparse", "seed=1"]`` → ``{"reward": ("gcr", "sparse"), "seed": ("1",)}``."""
    only: dict[str, tuple[str, ...]] = {}
    for item in items or []:
        key, eq, values = item.partition("=")
        key = key.strip()
        if not eq or key not in SELECTABLE or not values.strip():
            raise GcrError(
                f"--only {item!r}: give FIELD=VALUE[,VALUE...] with FIELD one of {', '.join(SELECTABLE)} "
                "(e.g. --only reward=gcr,sparse --only seed=1,2)"
            )
        only[key] = only.get(key, ()) + tuple(v.strip() for v in values.split(",") if v.strip())
    return only


def select(cells: list[Cell], only: dict[str, tuple[str, ...]]) -> list[Cell]:
    """The cells whose every field in ``only`` has one of its values; a value that no cell has is refused
    (a typo would otherwise select nothing, or less than meant, in silence)."""
    for key, values in only.items():
        have = {str(getattr(c, key)) for c in cells}
        unknown = [v for v in values if v not in have]
        if unknown:
            raise GcrError(
                f"--only {key}={','.join(values)}: no cell of these grids has {key} {', '.join(map(repr, unknown))}; "
                f"they have {', '.join(sorted(have, key=lambda v: (0, int(v), '') if v.isdigit() else (1, 0, v)))}"
            )
    return [c for c in cells if all(str(getattr(c, k)) in vs for k, vs in only.items())]


@dataclass
class Cell:
    """One run of an experiment: a grid point."""

    grid: str
    task: str
    reward: str
    agent: str
    demos: int
    variant: str
    seed: int
    env_steps: int
    minutes: float | None
    demo_data: str | None
    video_data: tuple[str, ...]
    sets: tuple[str, ...]
    cpu: bool = True
    lockstep: float | None = None
    image_size: int | None = None
    cpus: float = 2.0
    gpus: float = 0.0
    #: Why this cell cannot run (an unknown task/reward/agent, a missing data file); None: it can.
    invalid: str | None = None

    @property
    def name(self) -> str:
        parts = [self.task, self.reward, self.agent]
        if self.demos:
            parts.append(f"d{self.demos}")
        if self.variant:
            parts.append(self.variant)
        parts.append(f"s{self.seed}")
        return f"{self.grid}/{'-'.join(parts)}"

    @property
    def label(self) -> str:
        """What a comparison plots this cell's group as (everything but the seed)."""
        return self.reward + (f" ({self.variant})" if self.variant else "")

    @property
    def row(self) -> tuple[str, int]:
        return (self.task, self.demos)

    def describe(self) -> dict:
        return {k: v for k, v in dataclasses.asdict(self).items() if k != "invalid"}


@dataclass
class ExperimentSpec:
    name: str
    path: Path
    grids: list[dict]
    data: dict[str, DataSpec] = field(default_factory=dict)
    estimate: dict[str, float] = field(default_factory=dict)
    startup_s: float = 120.0
    description: str = ""
    #: Where the compact results go, relative to the spec file (None: EXPERIMENT_DIR/results).
    results: Path | None = None

    # --- loading ----------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | os.PathLike) -> ExperimentSpec:
        path = Path(path)
        if not path.exists():
            raise GcrError(
                f"{path}: no such experiment spec (the shipped ones are experiments/paper_cpu.toml and "
                "experiments/paper_gpu.toml)"
            )
        try:
            raw = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as e:
            raise GcrError(f"{path}: not valid TOML ({e})") from None
        return cls.from_dict(raw, path)

    @classmethod
    def from_dict(cls, raw: dict, path: Path = Path("spec.toml")) -> ExperimentSpec:
        unknown = set(raw) - TOP_KEYS
        if unknown:
            raise GcrError(f"{path}: unknown key(s) {sorted(unknown)}; a spec holds {', '.join(sorted(TOP_KEYS))}")
        grids = raw.get("grid") or []
        if not isinstance(grids, list) or not grids:
            raise GcrError(f"{path}: no [[grid]] tables; a spec needs at least one grid of runs")
        defaults = {k: v for k, v in raw.items() if k in GRID_KEYS and k not in ("name", "description")}
        merged, names = [], set()
        for i, g in enumerate(grids):
            bad = set(g) - GRID_KEYS
            if bad:
                raise GcrError(
                    f"{path}: grid {g.get('name', i)} has unknown key(s) {sorted(bad)}; a grid holds "
                    f"{', '.join(sorted(GRID_KEYS))}"
                )
            m = {**copy.deepcopy(defaults), **g}
            m["set"] = list(defaults.get("set", [])) + list(g.get("set", []))  # the grid's add to the defaults
            name = m.get("name") or f"grid{i}"
            if name in names or "/" in name:
                raise GcrError(f"{path}: grid name {name!r} is repeated or has a '/'; give each grid its own name")
            names.add(name)
            m["name"] = name
            for key in ("tasks", "rewards", "seeds"):
                if not m.get(key):
                    raise GcrError(f"{path}: grid {name} lists no {key}")
            if not m.get("env_steps"):
                raise GcrError(f"{path}: grid {name} has no env_steps budget")
            merged.append(m)
        data = {}
        for dname, d in (raw.get("data") or {}).items():
            bad = set(d) - DATA_KEYS
            if bad:
                raise GcrError(
                    f"{path}: data {dname} has unknown key(s) {sorted(bad)}; it holds {', '.join(sorted(DATA_KEYS))}"
                )
            if not d.get("path") and not d.get("task"):
                raise GcrError(f"{path}: data {dname} needs a task (to collect it) or a path (a file you have)")
            d = dict(d)
            if "cameras" in d:
                d["cameras"] = tuple(d["cameras"])
            data[dname] = DataSpec(name=dname, **d)
        return cls(
            name=str(raw.get("name") or path.stem),
            path=path,
            grids=merged,
            data=data,
            estimate={k: float(v) for k, v in (raw.get("estimate") or {}).items()},
            startup_s=float(raw.get("startup_s", 120.0)),
            description=str(raw.get("description", "")),
            results=(path.parent / raw["results"]).resolve() if raw.get("results") else None,
        )

    # --- cells ------------------------------------------------------------------------------
    def cells(self, grids: list[str] | None = None, only: dict[str, tuple[str, ...]] | None = None) -> list[Cell]:
        """The grids' cells in run order; ``only`` keeps those whose fields have one of the values given per
        field (``{"reward": ("gcr", "sparse"), "seed": ("1",)}``): a part of a grid run first."""
        from gcr.config import AGENTS, NO_MODEL_REWARDS, REWARDS
        from gcr.envs import TASKS
        from gcr.reward.oracle import ORACLES, no_oracle_message

        if grids:
            missing = set(grids) - {g["name"] for g in self.grids}
            if missing:
                raise GcrError(
                    f"{self.path}: no grid(s) {sorted(missing)}; it has {', '.join(g['name'] for g in self.grids)}"
                )
        out = []
        for g in self.grids:
            if grids and g["name"] not in grids:
                continue
            variants = g.get("variants") or {"": {}}
            for task, reward, agent, demos, (vname, v), seed in itertools.product(
                g["tasks"], g["rewards"], g.get("agents", ["rlpd"]), g.get("demos", [0]), variants.items(), g["seeds"]
            ):
                v = v or {}
                bad = set(v) - {"set", "video_data", "demo_data", "env_steps"}
                if bad:
                    raise GcrError(
                        f"{self.path}: variant {vname} of grid {g['name']} has unknown key(s) "
                        f"{sorted(bad)}; a variant holds set, video_data, demo_data, env_steps"
                    )
                fill = {"task": task, "demos": demos, "reward": reward, "agent": agent}
                demo_data = v.get("demo_data", g.get("demo_data"))
                video_data = v.get("video_data", g.get("video_data", []))
                cell = Cell(
                    grid=g["name"],
                    task=task,
                    reward=reward,
                    agent=agent,
                    demos=int(demos),
                    variant=vname,
                    seed=int(seed),
                    env_steps=int(v.get("env_steps", g["env_steps"])),
                    minutes=g.get("minutes"),
                    demo_data=demo_data.format(**fill) if demo_data and (agent == "rlpd" or demos) else None,
                    video_data=tuple(x.format(**fill) for x in video_data) if reward not in NO_MODEL_REWARDS else (),
                    sets=tuple(g.get("set", [])) + tuple(v.get("set", [])),
                    cpu=bool(g.get("cpu", True)),
                    lockstep=g.get("lockstep"),
                    image_size=g.get("image_size"),
                    cpus=float(g.get("cpus", 2.0)),
                    gpus=float(g.get("gpus", 0.0)),
                )
                problems = []
                if task not in TASKS:
                    problems.append(f"unknown task {task!r} (known: {', '.join(TASKS)})")
                if reward not in REWARDS:
                    problems.append(f"unknown reward {reward!r} (known: {', '.join(REWARDS)})")
                elif reward == "oracle" and task not in ORACLES:
                    problems.append(no_oracle_message(task))
                if agent not in AGENTS:
                    problems.append(f"unknown agent {agent!r} (known: {', '.join(AGENTS)})")
                for d in ([cell.demo_data] if cell.demo_data else []) + list(cell.video_data):
                    if d not in self.data and not d.endswith((".hdf5", ".h5")):
                        problems.append(f"data {d!r} is neither a [data] table of the spec nor an .hdf5 file")
                if agent == "rlpd" and not cell.demo_data:
                    problems.append("agent rlpd needs demo_data")
                cell.invalid = "; ".join(problems) or None
                out.append(cell)
        # Interleave rewards within a seed (seed 0: gcr, sparse, ...; then seed 1), so that a grid run in
        # parts has every reward's first seeds before anyone's later ones.
        order = {g["name"]: i for i, g in enumerate(self.grids)}
        rank = {(g["name"], r): i for g in self.grids for i, r in enumerate(g["rewards"])}
        out.sort(key=lambda c: (order[c.grid], c.task, c.demos, c.seed, c.variant, rank[(c.grid, c.reward)], c.agent))
        names = [c.name for c in out]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise GcrError(f"{self.path}: cells {sorted(dup)[:3]} appear twice; give the variants distinct names")
        return select(out, only) if only else out

    def data_spec(self, name: str) -> DataSpec:
        return self.data.get(name) or DataSpec(name=Path(name).stem, path=name)

    def estimate_s(self, cell: Cell) -> float:
        """Expected wall seconds of a cell (start-up plus env steps at the spec's rate for its task)."""
        keys = (
            f"{cell.task}.{cell.agent}.{cell.reward}",
            f"{cell.task}.{cell.reward}",
            f"{cell.task}.{cell.agent}",
            cell.task,
        )
        rate = next((self.estimate[k] for k in keys if k in self.estimate), 10.0)
        return self.startup_s + cell.env_steps / max(rate, 1e-6)


def train_config(spec: ExperimentSpec, cell: Cell, data_dir: Path):
    """The TrainConfig of a cell (files resolved under ``data_dir``)."""
    from gcr.config import TrainConfig

    changes: dict = {"reward": cell.reward, "agent": cell.agent, "seed": cell.seed}
    if cell.demo_data:
        changes["demos"] = str(spec.data_spec(cell.demo_data).file(data_dir))
    if cell.video_data:
        changes["videos"] = tuple(str(spec.data_spec(v).file(data_dir)) for v in cell.video_data)
    cfg = TrainConfig.preset(cell.task, cpu=cell.cpu, **changes)
    cfg.update(budget={"env_steps": cell.env_steps, "minutes": cell.minutes})
    if cell.demos:
        cfg.update(learner={"num_demos": cell.demos})
    if cell.lockstep is not None:
        cfg.update(actor={"max_steps_per_update": cell.lockstep})
    if cell.image_size:
        cfg.update(env={"image_size": cell.image_size})
    cfg.apply_overrides(cell.sets, flag=f"{spec.path}: grid {cell.grid}: set")
    cfg.update(runtime={"stop_on_failed_role": True})  # unattended: a role that keeps dying is a crash
    return cfg


#: Fields that are left out of a cell's settings while None (added after cells were recorded).
_ADDED_LATER = (
    ("env", "robot"),  # None: the in-process simulator
    ("reward_model", "steps_per_env_step"),  # None: the wall-clock cap alone
    ("env", "render_size"),  # None: the cameras render at image_size
    ("env", "crop"),  # {}: no camera is cropped
)


def settings(spec: ExperimentSpec, cell: Cell, data_dir: Path, cfg=None) -> dict:
    """What the cell computes: its TrainConfig (``cfg``, built when not given) less the budget and
    machine choices, data by recipe."""
    d = (cfg or train_config(spec, cell, data_dir)).to_dict()
    for path in _VOLATILE:
        node = d
        for k in path[:-1]:
            node = node.get(k, {})
        node.pop(path[-1], None)
    # Settings added after cells were recorded are left out while off, so those cells keep their hash.
    if (d.get("interventions") or {}).get("device") is None:
        d.pop("interventions", None)
    for key in [k for k in d.get("runtime", {}) if k.startswith("wandb")]:
        d["runtime"].pop(key)  # where the metrics are also sent changes nothing the cell computes
    # The placement (added later): cells that ran as processes keep their hash; in-process cells record
    # it with its schedule settings, which only they use.
    from gcr.runtime.inprocess import INPROCESS_SETTINGS, resolve_placement

    rt = d.get("runtime", {})
    if resolve_placement(cfg or train_config(spec, cell, data_dir)) == "processes":
        for key in ("placement", *INPROCESS_SETTINGS):
            rt.pop(key, None)
    else:
        rt["placement"] = "inprocess"
    for section, key in _ADDED_LATER:
        if d.get(section, {}).get(key) in (None, {}):
            d.get(section, {}).pop(key, None)
    for section, key, before in SAVED_BEFORE:  # the committed cells pin these at what they ran
        if d.get(section, {}).get(key, before) == before:
            d.get(section, {}).pop(key, None)
    for section, key, then in REMOVED:  # recorded cells hashed these
        d.setdefault(section, {}).setdefault(key, then)
    d["data"] = {
        "demos": _data_identity(spec, cell.demo_data),
        "videos": [_data_identity(spec, v) for v in cell.video_data],
    }
    return d


def _data_identity(spec: ExperimentSpec, name: str | None):
    if not name:
        return None
    ds = spec.data_spec(name)
    return {"name": ds.name, **ds.recipe()} if ds.collected else {"path": str(Path(ds.path).resolve())}


def settings_hash(s: dict) -> str:
    return hashlib.sha256(json.dumps(s, sort_keys=True).encode()).hexdigest()[:16]


def diff(a: dict, b: dict, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two settings dicts."""
    out = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += diff(va, vb, f"{prefix}{k}.")
        elif va != vb:
            out.append(f"{prefix}{k}: {json.dumps(va)} -> {json.dumps(vb)}")
    return out
