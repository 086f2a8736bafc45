"""MkDocs hook: the reference tables of the documentation, generated from the code at build time.

A page asks for a table with a marker line ``<!-- table: NAME ARG ... -->``; ``on_page_markdown`` replaces it with
the Markdown that ``TABLES[NAME](*ARGS)`` returns. Field names, sizes, slices, bounds, defaults and values come from
the code objects (``ObservationLayout``, ``EnvConfig`` and the other option dataclasses, the metric declaration
``formation_env.metrics.METRICS`` (name, unit, scope, meaning), a live env's infos, ``TERMINATION_REASONS``, the
limits of ``formation_env.validation`` ...), the meanings from their docstrings. Only the meanings of the other info
keys and of the termination reasons are written here (``INFO_MEANINGS``, ``TERMINATION_MEANINGS``), because the code
has no per-key text for them; every generator raises
when the code has a field that has no meaning, so a new field cannot be left out of the docs silently
(``tests/test_docs.py``). An unknown table name or a bad argument also raises, which fails the build.

Imports ``formation_env`` only (numpy, numba, gymnasium; no casadi, no torch). Module listings (``layout``, ``api``)
read the source files with ``ast`` and import nothing.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import importlib
import inspect
import re
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # document the checkout being built, not another installed copy of the package
    sys.path.insert(0, str(ROOT))
MARKER = re.compile(r"^<!-- table: ([a-z-]+)((?: [^ >]+)*) -->[ \t]*$", re.MULTILINE)
TABLES: dict[str, Callable[..., str]] = {}


def table(name: str) -> Callable[[Callable[..., str]], Callable[..., str]]:
    def register(function: Callable[..., str]) -> Callable[..., str]:
        TABLES[name] = function
        return function

    return register


def render(name: str, *args: str) -> str:
    """The Markdown of table ``name`` (``ValueError`` for an unknown one)."""
    if name not in TABLES:
        raise ValueError(f"unknown generated table {name!r}; tables: {sorted(TABLES)}")
    return TABLES[name](*args)


RAW_OUTPUTS = ("suite/", "figures/")
"""Folders of saved command outputs (``suite.md``, ``results.md``), shown as they were written."""
IMAGE = re.compile(r"!\[([^\]]*)\]\(([^)\s]+)\)")


def on_page_markdown(markdown: str, page=None, config=None, files=None) -> str:
    where = getattr(getattr(page, "file", None), "src_uri", "")

    def replace(match: re.Match) -> str:
        try:
            return render(match.group(1), *match.group(2).split())
        except Exception as exc:  # name the page: MkDocs would only show the traceback
            raise RuntimeError(f"{where or '?'}: generated table {match.group(0)!r}: {exc}") from exc

    if where.startswith(RAW_OUTPUTS):
        markdown = missing_images(markdown, ROOT / "docs" / Path(where).parent)
    return MARKER.sub(replace, markdown)


def missing_images(markdown: str, folder: Path) -> str:
    """A saved output's image links whose file was not saved with it (a run with ``--no-plots``, or only its tables
    copied) become a note, so that the page stays as written and the build strict."""

    def note(match: re.Match) -> str:
        if "://" in match.group(2) or (folder / match.group(2)).exists():
            return match.group(0)
        return f"*({match.group(1) or match.group(2)}: not saved with this run)*"

    return IMAGE.sub(note, markdown)


# ---------------------------------------------------------------------------------------------- helpers


_CODE_SPAN = re.compile(r"(`+)(?:.+?)\1")


def _cell(text: str) -> str:
    """A table cell: one line, ``|`` escaped outside code spans (inside them the table reads it as text)."""
    text, out, start = text.replace("\n", " "), [], 0
    for span in _CODE_SPAN.finditer(text):
        out += [text[start : span.start()].replace("|", "\\|"), span.group(0)]
        start = span.end()
    return "".join(out) + text[start:].replace("|", "\\|")


def _md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_cell(cell) for cell in row) + " |" for row in rows]
    return "\n".join(lines)


def _code(value: object) -> str:
    return f"`{value}`"


def _number(value: float) -> str:
    """A number as the docs write it: 2^62, 2^63 - 1, 10^6, 0.05."""
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value))
    if isinstance(value, (int, np.integer)) and abs(int(value)) >= 2**20:
        n = int(value)
        for offset, text in ((0, ""), (1, " - 1")):
            if (n + offset) & (n + offset - 1) == 0:
                return f"2^{(n + offset).bit_length() - 1}{text}"
    value = float(value)
    if value >= 1e5 and np.log10(value).is_integer():
        return f"10^{int(np.log10(value))}"
    return f"{value:.6g}"


def _resolve(path: str) -> object:
    """``package.module.Name`` -> the object (``ValueError`` naming the path when it does not exist)."""
    module, _, name = path.rpartition(".")
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError, ValueError) as exc:
        raise ValueError(f"no code object {path!r}") from exc


def attribute_sections(cls: type) -> list[dict[str, str]]:
    """The ``Attributes:`` sections of a Google-style class docstring, each ``{name: description}``."""
    lines = inspect.cleandoc(cls.__doc__ or "").splitlines()
    sections: list[dict[str, str]] = []
    current: dict[str, str] | None = None
    name = None
    for line in lines:
        if line.strip() == "Attributes:":
            current, name = {}, None
            sections.append(current)
            continue
        if current is None:
            continue
        if not line.strip():
            continue
        indent = len(line) - len(line.lstrip())
        if indent == 0:
            current = None
            continue
        entry = re.match(r"^ {4}(\w+)(?: \([^)]*\))?: (.*)$", line)
        if entry and indent == 4:
            name = entry.group(1)
            current[name] = entry.group(2).strip()
        elif name is not None:
            current[name] += " " + line.strip()
    return sections


def _default(field: dataclasses.Field) -> str:
    if field.default is not dataclasses.MISSING:
        return _code(repr(field.default))
    if field.default_factory is not dataclasses.MISSING:
        factory = field.default_factory
        return _code(f"{factory.__name__}()") if isinstance(factory, type) else _code(repr(factory()))
    return "required"


def attribute_docs(module_name: str) -> dict[str, str]:
    """Module-level ``NAME = value`` assignments followed by a string (attribute docstrings): ``{NAME: text}``."""
    module = importlib.import_module(module_name)
    tree = ast.parse(Path(module.__file__).read_text())
    out = {}
    for node, after in zip(tree.body, tree.body[1:]):
        if isinstance(node, (ast.Assign, ast.AnnAssign)) and isinstance(after, ast.Expr) \
                and isinstance(after.value, ast.Constant) and isinstance(after.value.value, str):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for target in targets:
                if isinstance(target, ast.Name):
                    out[target.id] = " ".join(after.value.value.split())
    return out


# ---------------------------------------------------------------------------------------------- option dataclasses


@table("fields")
def fields_table(path: str, section: str = "all") -> str:
    """Every field of the dataclass ``path`` with its default and the meaning from its ``Attributes:`` docstring;
    ``section``: ``all`` or the index of one ``Attributes:`` section (then only its fields)."""
    cls = _resolve(path)
    if not dataclasses.is_dataclass(cls):
        raise ValueError(f"{path} is not a dataclass")
    sections = attribute_sections(cls)
    documented = {k: v for s in sections for k, v in s.items()}
    fields = dataclasses.fields(cls)
    missing = [f.name for f in fields if f.name not in documented]
    if missing:
        raise ValueError(f"{path}: field(s) {missing} have no entry in the docstring's Attributes section")
    if section != "all":
        index = int(section)
        if not 0 <= index < len(sections):
            raise ValueError(f"{path} has {len(sections)} Attributes section(s), not {index + 1}")
        fields = [f for f in fields if f.name in sections[index]]
    rows = [[_code(f.name), _default(f), documented[f.name]] for f in fields]
    return _md_table(["name", "default", "meaning"], rows)


# ---------------------------------------------------------------------------------------------- observations

_OBS_LINE = re.compile(r"^ {4}(\S+(?:, \S+)*)\s{2,}(\d+(?: N)?)\s{2,}(\S.*)$")


def observation_meanings() -> tuple[dict[str, str], dict[str, str]]:
    """``(follower, leader)``: field name (``d_LF{i}`` for the per-follower ones) -> meaning, read from the field
    list in the docstring of ``formation_env.observations``."""
    import formation_env.observations as observations

    follower: dict[str, str] = {}
    leader: dict[str, str] = {}
    target = None
    previous = ""
    for line in (observations.__doc__ or "").splitlines():
        if line.startswith("Follower"):
            target = follower
        elif line.startswith("Leader"):
            target = leader
        match = _OBS_LINE.match(line)
        if target is None or not match:
            continue
        names, _, meaning = match.groups()
        meaning = " ".join(meaning.split())
        if meaning.startswith("..."):  # "... leader velocity": the broadcast of the line above
            meaning = previous.split(":")[0] + ":" + meaning[3:]
        if meaning == "own state (as above)":  # the leader's: the follower's words, always in its observation
            for name in names.split(", "):
                target[name] = re.sub(r"\s*\(only with include_position=True\)", "", follower[name])
        else:
            for name in names.split(", "):
                target[name] = meaning
        previous = meaning
    return follower, leader


@functools.cache
def _observation_env(scenario: str):
    import formation_env

    return formation_env.parallel_env(scenario)


def _bounds(low: np.ndarray, high: np.ndarray) -> str:
    lo, hi = float(np.min(low)), float(np.max(high))
    if np.isinf(lo) and np.isinf(hi):
        return "unbounded"
    return f"[{lo:.4g}, {hi:.4g}]"


@table("observations")
def observations_table(role: str, scenario: str = "paper-2") -> str:
    """The observation of ``role`` (``follower`` or ``leader``) in ``scenario``: every field of its
    ``ObservationLayout`` with slice, size, the bounds of its ``Box`` and its meaning."""
    from formation_env.observations import follower_layout

    env = _observation_env(scenario)
    agent = {"follower": "follower_1", "leader": "leader"}.get(role)
    if agent is None:
        raise ValueError(f"role must be follower or leader, got {role!r}")
    layout, space = env.observation_layout(agent), env.observation_space(agent)
    meanings = observation_meanings()[0 if role == "follower" else 1]
    rows = []
    fields = list(layout.slices.items())
    if role == "follower":  # the fields that only some options add: x (include_position=True)
        extra = [n for n in follower_layout(include_position=True).names if n not in layout.slices]
        fields = [(n, None) for n in extra] + fields
    for name, sl in fields:
        key = name if name in meanings else re.sub(r"\d+$", "{i}", name)
        if key not in meanings:
            raise ValueError(f"observation field {name!r} of the {role} has no meaning in the field list of the "
                             "formation_env.observations docstring")
        if sl is None:
            size = dict(follower_layout(include_position=True).fields)[name]
            rows.append([_code(name), "-", str(size), "unbounded", meanings[key]])
        else:
            rows.append([_code(name), f"{sl.start}:{sl.stop}", str(sl.stop - sl.start),
                         _bounds(space.low[sl], space.high[sl]), meanings[key]])
    return _md_table(["name", "slice", "size", "bounds", "meaning"], rows)


@table("observation-sizes")
def observation_sizes_table() -> str:
    """The size of each agent's observation in every built-in scenario and for each option that changes it."""
    import formation_env
    from formation_env.observations import follower_layout, leader_layout

    rows = []
    for name in formation_env.scenario_names():
        sc = formation_env.make_scenario(name)
        rows.append([_code(name), str(sc.n_followers), str(sc.horizon), str(leader_layout(sc.n_followers,
                                                                                         sc.horizon).size),
                     str(follower_layout().size), str(follower_layout(include_position=True).size),
                     str(follower_layout(broadcast_position=False).size)])
    return _md_table(["scenario", "M", "N", "leader", "follower", "follower, `include_position=True`",
                      "follower, `broadcast_position=False`"], rows)


# ---------------------------------------------------------------------------------------------- actions

INPUT_NAMES = (("T", "thrust", "N"), ("tau_x", "roll torque", "N m"), ("tau_y", "pitch torque", "N m"),
               ("tau_z", "yaw torque", "N m"))


@table("actions")
def actions_table() -> str:
    """Each action entry, the input of eq. 4 it sets, and that input at a = -1, 0, +1 for the default airframe
    (``formation_env.actions.action_to_input``; the torques at hover thrust)."""
    from formation_env.actions import ACTION_DIM, action_to_input
    from formation_env.dynamics import INPUT_DIM, QuadrotorParams

    if not len(INPUT_NAMES) == ACTION_DIM == INPUT_DIM:
        raise ValueError(f"INPUT_NAMES has {len(INPUT_NAMES)} entries, the code {ACTION_DIM} actions")
    params = QuadrotorParams()
    rows = []
    for i, (symbol, what, unit) in enumerate(INPUT_NAMES):
        values = []
        for a in (-1.0, 0.0, 1.0):
            action = np.zeros(ACTION_DIM, np.float32)
            action[i] = a
            values.append(_number(round(float(action_to_input(action, params)[i]), 4)))
        rows.append([str(i), f"{what} `{symbol}` [{unit}]", *values])
    return _md_table(["index", "input", "a = -1", "a = 0", "a = +1"], rows)


# ---------------------------------------------------------------------------------------------- infos and metrics

INFO_MEANINGS = {
    "connected": "the follower is inside the leader's radius r (the leader: all followers of the team are)",
    "action_clipped": "the agent's action left the box [-1, 1] and was clipped",
    "termination_reason": "why the episode ended, an int code (0: it did not; the codes are in the next table)",
    "active": "the follower is in the team (False from the step its motors stop, option `failure_follower`)",
    "failed": "the follower's motors stopped in this step (option `failure_follower`)",
}
"""The meaning of every info key that is not a metric (the metrics' meanings are ``formation_env.metrics.METRICS``;
``leader_<key>`` of ``vector_env`` is the leader's ``<key>``)."""


@functools.cache
def live_infos() -> tuple[dict, dict]:
    """``(parallel_env infos of the leader after reset, vector_env infos after reset)`` for paper-2 (E = 2)."""
    import formation_env

    env = formation_env.parallel_env("paper-2")
    _, infos = env.reset(seed=0)
    env.close()
    venv = formation_env.vector_env("paper-2", 2, seed=0)
    _, vinfos = venv.reset()
    venv.close()
    return infos["leader"], vinfos


def _meanings() -> dict[str, str]:
    """Every info key's meaning: the metrics' from their declaration, then ``INFO_MEANINGS``."""
    from formation_env import metrics

    return {**{m.name: m.meaning for m in metrics.METRICS if m.info}, **INFO_MEANINGS}


def _info_meaning(key: str) -> str:
    meanings = _meanings()
    if key in meanings:
        return meanings[key]
    if key.startswith("leader_") and key[len("leader_"):] in meanings:
        return f"the leader's `{key[len('leader_'):]}`"
    raise ValueError(f"info key {key!r} has no meaning: not in formation_env.metrics.METRICS nor in docs/hooks.py "
                     "INFO_MEANINGS")


@table("infos")
def infos_table(front_end: str) -> str:
    """The infos of ``parallel_env`` (per agent) or ``vector_env`` (arrays), read from live envs after a reset."""
    from formation_env.metrics import METRIC_NAMES, PRIVILEGED_INFOS

    parallel, vector = live_infos()
    if front_end == "parallel":
        rows = []
        for key, value in parallel.items():
            row = METRIC_NAMES.index(key) if key in METRIC_NAMES else None
            rows.append([_code(key), _code(type(value).__name__), "yes" if key in PRIVILEGED_INFOS else "",
                         "-" if row is None else str(row), _info_meaning(key)])
        return _md_table(["key", "type", "privileged", "metrics row", "meaning"], rows)
    if front_end == "vector":
        shapes = {(2, 2): "(E, M)", (2,): "(E,)"}
        rows = []
        for key, value in vector.items():
            value = np.asarray(value)
            base = key[len("leader_"):] if key.startswith("leader_") else key
            rows.append([_code(key), shapes.get(value.shape, str(value.shape)), _code(value.dtype),
                         "yes" if base in PRIVILEGED_INFOS else "", _info_meaning(key)])
        return _md_table(["key", "shape", "dtype", "privileged", "meaning"], rows)
    raise ValueError(f"front end must be parallel or vector, got {front_end!r}")


@table("metrics")
def metrics_table() -> str:
    """The rows of the world's per-agent metrics array ``metrics`` (B, len(METRICS), M + 1), from their declaration
    ``formation_env.metrics.METRICS`` (name, unit, scope, meaning)."""
    from formation_env.metrics import METRICS

    parallel, vector = live_infos()
    rows = []
    for i, metric in enumerate(METRICS):
        name = metric.name
        if not metric.info:
            used = "- (the reward is its negative)"
        else:
            keys = [k for k in (name, f"leader_{name}") if k in parallel or k in vector]
            if not keys:
                raise ValueError(f"metric {name!r} is in no info of parallel_env or vector_env")
            used = ", ".join(_code(k) for k in keys)
        rows.append([str(i), _code(name), metric.unit, metric.scope, used, metric.meaning])
    return _md_table(["row", "metric", "unit", "scope", "info keys", "meaning"], rows)


# ---------------------------------------------------------------------------------------------- termination


def termination_meanings() -> dict[str, str]:
    """The meaning of each termination reason, with the values of the code (``paper-2``'s limits)."""
    import formation_env
    from formation_env import termination as t

    sc = formation_env.make_scenario("paper-2")
    return {
        "": "not terminated",
        t.FLIPPED: f"a quad's body z axis tilts past `Scenario.max_tilt_deg` ({_number(sc.max_tilt_deg)} deg)",
        t.COLLISION: f"two quads are closer than `Scenario.collision_distance` ({_number(sc.collision_distance)} m, "
                     "centre to centre)",
        t.NONFINITE: "a state component is NaN or inf",
        t.OUT_OF_BOUNDS: f"a state leaves `termination.STATE_BOUNDS` ({_number(t.POSITION_BOUND)} m, "
                         f"{_number(t.VELOCITY_BOUND)} m/s, {_number(t.RATE_BOUND)} rad/s)",
        t.DISCONNECTED: "option `terminate_on_disconnect=True`: a follower left the leader's radius r",
        t.GROUND: "option `ground=True`: a team quad reached z = 0",
        t.FAILED: "option `failure_follower`: that follower's motors stopped; only it leaves, the team goes on",
    }


@table("termination")
def termination_table() -> str:
    """Every code of ``TERMINATION_REASONS`` with its constant, name, cause and the reward of that step."""
    from formation_env import termination as t
    from formation_env.rewards import CostWeights

    meanings = termination_meanings()
    constants = {getattr(t, n): n for n in dir(t) if n.endswith("_CODE") and isinstance(getattr(t, n), int)}
    rows = []
    for code, name in enumerate(t.TERMINATION_REASONS):
        if name not in meanings:
            raise ValueError(f"termination reason {name!r} has no meaning in docs/hooks.py termination_meanings")
        reward = (f"`-crash_penalty` ({_number(CostWeights().crash_penalty)}) for every agent"
                  if name in t.UNDEFINED_COST else "the stage cost" if code else "")
        rows.append([str(code), _code(constants.get(code, "-")), _code(repr(name)), meanings[name], reward])
    return _md_table(["code", "constant", "name", "when", "reward of that step"], rows)


# ---------------------------------------------------------------------------------------------- limits, scenarios

LIMITS = ("formation_env.termination.STATE_BOUNDS", "formation_env.disturbances.MAX_WIND_FORCE",
          "formation_env.disturbances.MAX_MOTOR_LAG", "formation_env.sensing.MAX_RANGE_NOISE_STD",
          "formation_env.sensing.MAX_BEARING_NOISE_STD", "formation_env.validation.MAX_STEPS",
          "formation_env.validation.MAX_SEED", "formation_env.vector.MAX_NUM_ENVS")


@table("limits")
def limits_table() -> str:
    """The upper bounds that option validation applies, with their values and attribute docstrings."""
    rows = []
    for path in LIMITS:
        module, _, name = path.rpartition(".")
        docs = attribute_docs(module)
        if name not in docs:
            raise ValueError(f"{path} has no attribute docstring")
        value = _resolve(path)
        if isinstance(value, np.ndarray):  # a state-sized vector: one bound per part of the state
            from formation_env.dynamics import OMEGA, POS, QUAT, VEL

            parts = (("x", POS, "m"), ("v", VEL, "m/s"), ("q", QUAT, ""), ("omega", OMEGA, "rad/s"))
            shown = ", ".join(f"{n} {_number(value[sl].max())} {unit}".strip() for n, sl, unit in parts)
        else:
            shown = _number(value)
        rows.append([_code(path.removeprefix("formation_env.")), shown, docs[name]])
    return _md_table(["constant", "value", "meaning"], rows)


@table("scenarios")
def scenarios_table() -> str:
    """The built-in scenarios: followers, slots, sensing radius, period, horizon, episode length."""
    import formation_env

    rows = []
    for name in formation_env.scenario_names():
        sc = formation_env.make_scenario(name)
        slots = ", ".join(f"F{i} ({', '.join(_number(c) for c in row)})" for i, row in enumerate(sc.chi_hat_FL, 1))
        rows.append([_code(name), str(sc.n_followers), slots, _number(sc.sensing_radius), _number(sc.delta),
                     str(sc.horizon), f"{sc.max_cycles} ({_number(sc.max_cycles * sc.delta)} s)",
                     _code(repr(sc.v_hat))])
    return _md_table(["scenario", "M", "chi_hat_{F_i L} [m]", "r [m]", "delta [s]", "N", "max_cycles",
                      "v_hat"], rows)


@table("metadata")
def metadata_table() -> str:
    """``FormationParallelEnv.metadata``."""
    from formation_env.env import FormationParallelEnv

    return _md_table(["key", "value"], [[_code(k), _code(repr(v))] for k, v in FormationParallelEnv.metadata.items()])


# ---------------------------------------------------------------------------------------------- modules


_ABBREVIATIONS = ("eq", "eqs", "al", "fig", "figs", "e.g", "i.e", "vs", "cf")


def _first_sentence(path: Path) -> str:
    """The first sentence of a module's docstring (a period that does not end "eq." or "et al.")."""
    doc = ast.get_docstring(ast.parse(path.read_text())) or ""
    paragraph = " ".join(doc.split("\n\n")[0].split())
    for match in re.finditer(r"\.(?=\s|$)", paragraph):
        word = re.search(r"([\w.]*)$", paragraph[: match.start()]).group(1).lower()
        if word not in _ABBREVIATIONS:
            return paragraph[: match.start()]
    return paragraph.rstrip(".")


def modules(package: str) -> list[str]:
    """Every module of ``package`` (a folder of the repository), packages first, read from the file system."""
    found = []
    for path in sorted((ROOT / package).rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        if "__pycache__" in parts or not all((ROOT / Path(*parts[:i]) / "__init__.py").exists()
                                             for i in range(1, len(parts))):
            continue
        found.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return found


@table("layout")
def layout_table(package: str) -> str:
    """The files of ``package``: every module with the first sentence of its docstring, and the data folders."""
    rows = []
    for path in sorted((ROOT / package).rglob("*")):
        rel = path.relative_to(ROOT)
        if "__pycache__" in rel.parts or any(p.startswith(".") for p in rel.parts):
            continue
        if path.suffix == ".py":
            rows.append([_code(rel.as_posix()), _first_sentence(path) or "(no docstring)"])
        elif path.is_dir() and not (path / "__init__.py").exists() and (path.parent / "__init__.py").exists():
            files = [f for f in path.rglob("*") if f.is_file() and "__pycache__" not in f.parts]
            rows.append([_code(rel.as_posix() + "/"), f"data: {len(files)} file(s)"])
    return _md_table(["file", "what"], rows)


@table("api")
def api_directives(package: str) -> str:
    """mkdocstrings directives (``::: module``) for every module of ``package``."""
    return "\n\n".join(f"::: {name}" for name in modules(package))


# ---------------------------------------------------------------------------------------------- the suite's conditions


def suite_conditions() -> tuple[dict[str, object], list[dict[str, object]]]:
    """``(COMMON_OPTIONS, [{name, options, summary, rationale}, ...])`` of ``baselines/suite.py``, read from its
    source with ``ast`` (``baselines`` is not imported: it would pull in the controllers' libraries)."""
    tree = ast.parse((ROOT / "baselines" / "suite.py").read_text())
    common, conditions = None, None
    for node in tree.body:
        target = node.target if isinstance(node, ast.AnnAssign) else node.targets[0] if isinstance(
            node, ast.Assign) else None
        if isinstance(target, ast.Name) and target.id == "COMMON_OPTIONS":
            common = ast.literal_eval(node.value)
        if isinstance(target, ast.Name) and target.id == "ROBUSTNESS_CONDITIONS":
            conditions = []
            for call in node.value.elts:
                values = dict(zip(("name", "options", "summary", "rationale"),
                                  (ast.literal_eval(a) for a in call.args)))
                values.update({k.arg: ast.literal_eval(k.value) for k in call.keywords})
                conditions.append(values)
    if common is None or conditions is None:
        raise ValueError("baselines/suite.py has no COMMON_OPTIONS or ROBUSTNESS_CONDITIONS literal")
    return common, conditions


@table("conditions")
def conditions_table() -> str:
    """The robustness suite's conditions (``baselines.suite.ROBUSTNESS_CONDITIONS``): env options, what, why; every
    option is checked against ``EnvConfig``."""
    from formation_env import EnvConfig

    common, conditions = suite_conditions()
    valid = set(EnvConfig.option_names())
    rows = []
    for c in conditions:
        options = {**c.get("options", {})}
        unknown = sorted(set(options) - valid)
        if unknown:
            raise ValueError(f"condition {c['name']!r}: {unknown} are not EnvConfig options")
        shown = ", ".join(f"`{k}={v!r}`" for k, v in options.items()) or "-"
        rows.append([_code(c["name"]), shown, c.get("summary", ""), c.get("rationale", "")])
    text = _md_table(["condition", "env options", "what", "why these values"], rows)
    return text + "\n\nEvery condition also sets " + ", ".join(f"`{k}={v!r}`" for k, v in common.items()) + "."


# ---------------------------------------------------------------------------------------------- the controllers


def registered_controllers() -> list[dict[str, object]]:
    """The ``register(...)`` calls at module level of ``baselines/controllers.py``, read with ``ast``: name and
    keyword arguments (``description`` evaluated against the module's simple constants; ``baselines`` is not
    imported)."""
    path = ROOT / "baselines" / "controllers.py"
    tree = ast.parse(path.read_text())
    namespace: dict[str, object] = {"Path": Path, "__file__": str(path)}
    found = []
    for node in tree.body:
        if isinstance(node, (ast.Assign, ast.AnnAssign)) and node.value is not None:
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            try:
                value = eval(compile(ast.Expression(node.value), str(path), "eval"), namespace)
            except Exception:  # not a simple constant (a function call into the package): not needed
                continue
            for target in targets:
                if isinstance(target, ast.Name):
                    namespace[target.id] = value
        call = node.value if isinstance(node, ast.Expr) else None
        if isinstance(call, ast.Call) and isinstance(call.func, ast.Name) and call.func.id == "register":
            entry: dict[str, object] = {"name": ast.literal_eval(call.args[0])}
            for keyword in call.keywords:
                if keyword.arg == "description":
                    entry["description"] = eval(compile(ast.Expression(keyword.value), str(path), "eval"),
                                                namespace)
                elif keyword.arg in ("path", "own_leader", "batchable"):
                    entry[keyword.arg] = ast.literal_eval(keyword.value)
                elif keyword.arg == "family":
                    entry["family"] = True
            found.append(entry)
    if not found:
        raise ValueError("no register(...) call found in baselines/controllers.py")
    return found


@table("controllers")
def controllers_table() -> str:
    """The built-in controllers of the registry (``baselines.controllers``), as ``--controllers`` / ``--leaders``
    name them."""
    rows = []
    for c in registered_controllers():
        name = c["name"]
        spelled = {"none": f"`{name}`", "optional": f"`{name}` or `{name}:PATH`",
                   "required": f"`{name}:PATH`"}[c.get("path", "none")]
        leads = "own leader" if c.get("own_leader") else "yes" if c.get("family") else "-"
        rows.append([spelled, leads, "yes" if c.get("batchable") else "", str(c.get("description", ""))])
    return _md_table(["controller", "as leader (`--leaders`)", "batched", "what"], rows)
