"""A new controller is one module and one registry line; a new control task is one module
(for its system) and one registry line: both are added here, from the test suite alone, and
run by the closed loop every task runs through (:func:`koopcli.control.runner.run_task`,
the core of ``koop control``), its schema and its report rendering.

The toy system is a double integrator (position m, velocity m/s, force per unit mass), whose
exact linear model is its Koopman model: Koopman MPC must reach every target, and the
passive controller none.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, Literal

import numpy as np
import pytest
from pydantic import BaseModel, ConfigDict

from koopcli.control.controllers import ControllerKind, ControllerSpec
from koopcli.control.cost import MPCSetup, MPCWeights
from koopcli.control.schema import ControllerResult, ControlResults, Strict, Summary
from koopcli.control.section import Item, Paragraph, SolveTimes
from koopcli.control.task import Baseline, ControlTask, Streams, TaskSet, Tuning
from koopcli.registry import Registry

DT = 0.05

# --- the toy controller: this module and one registry line -------------------------------


class Bang:
    """Saturated PD on the first state component: full force towards the target."""

    def __init__(self, u_max: float) -> None:
        self.u_max = u_max

    def reset(self) -> None:
        pass

    def control(self, x: np.ndarray, target: Any) -> float:
        r = float(np.ravel(target)[0])
        return float(np.clip(8.0 * (r - x[0]) - 4.0 * x[1], -self.u_max, self.u_max))


class BangKind(ControllerKind):
    kind = "bang"
    role = "bang"
    colour = "tab:pink"

    @classmethod
    def offers(cls, task: Any, models: Mapping[str, Any]) -> list[ControllerSpec]:
        u_max = float(np.max(task.mpc().u_max))
        return [ControllerSpec("bang", cls.kind, cls.role, "Bang (saturated PD)", cls.colour,
                               lambda: Bang(u_max))]


# --- the toy system and its task: one module and one registry line ------------------------


class ToySystem:
    """A unit-mass double integrator (the parts of a System a task uses)."""

    name = "toy"
    input_names = ("u",)
    n_input = 1

    def step(self, x: np.ndarray, u: float) -> np.ndarray:
        return np.array([x[0] + DT * x[1] + 0.5 * DT * DT * u, x[1] + DT * u])


class ToyConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    task: Literal["toy"] = "toy"
    models: tuple[str, ...] = ("exact",)
    horizon: int = 20
    run_duration: float = 3.0
    n_tasks: int = 6
    tol: float = 0.05
    gains: tuple[float, ...] = (0.5, 2.0, 8.0)
    confidence: float = 0.95


class ToyRun(Strict):
    success: bool
    final_error: float


class ToySummary(Summary):
    mean_final_error: float


class ToyResults(ControlResults):
    task: Literal["toy"]
    gain: dict[str, float]
    tasks: list[dict[str, float]]
    controllers: dict[str, ControllerResult[ToySummary, ToyRun]]


class _Run:
    def __init__(self, x: np.ndarray, solve_s: np.ndarray, target: float) -> None:
        self.x, self.solve_s, self.target = x, solve_s, target


class ToyTask(ControlTask):
    name: ClassVar[str] = "toy"
    system: ClassVar[str] = "toy"
    Config: ClassVar[type[BaseModel]] = ToyConfig
    Results: ClassVar[type[BaseModel]] = ToyResults
    tuning_stream: ClassVar[str] = "toy-tuning"
    passive_label: ClassVar[str | None] = "No input"

    def _draw(self, n: int, stream: str) -> TaskSet:
        # 0.2-1 m away on alternating sides: the passive run never ends within tol of one
        targets = self.streams.rng(stream).uniform(0.2, 1.0, n) * (-1.0) ** np.arange(n)
        return TaskSet(np.zeros((n, 2)), targets, [{"target": float(r)} for r in targets],
                       {"all": np.ones(n, bool)})

    def held_out(self) -> TaskSet:
        return self._draw(self.cfg.n_tasks, "tasks")

    def tuning(self) -> TaskSet:
        return self._draw(3, self.tuning_stream)

    def mpc(self) -> MPCSetup:
        return MPCSetup(MPCWeights.diagonal([100.0, 1.0], 1e-3, 1e-3), self.cfg.horizon, 1.0,
                        1e-6, 4000, 1)

    def tuning_note(self) -> str:
        return f"the P gain on 3 tasks ({len(self.cfg.gains)} gains)"

    def tune(self, tasks: TaskSet) -> Tuning:
        def err(k: float) -> float:
            runs = self.run(_P(k), tasks, np.arange(tasks.n))
            return float(np.mean([abs(r.x[-1, 0] - r.target) for r in runs]))

        self.gain = min(self.cfg.gains, key=err)
        return Tuning("gain", {"k": self.gain})

    gain: float | None = None

    def feedback(self) -> Baseline | None:
        k = self.gain
        return None if k is None else Baseline("p", "P (tuned)", lambda: _P(k))

    def run(self, controller: Any, tasks: TaskSet, idx: np.ndarray) -> list[Any]:
        out = []
        for i in idx:
            controller.reset()
            x = np.empty((self.n_steps + 1, 2))
            x[0] = tasks.starts[i]
            solve = np.empty(self.n_steps)
            for k in range(self.n_steps):
                solve[k] = 1e-4
                x[k + 1] = self.system.step(x[k], float(controller.control(x[k],
                                                                           tasks.targets[i])))
            out.append(_Run(x, solve, float(tasks.targets[i])))
        return out

    def score(self, run: Any, task: int) -> dict[str, Any]:
        err = float(abs(run.x[-1, 0] - run.target))
        return {"success": err <= self.cfg.tol, "final_error": err}

    def summarise(self, records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
        k = sum(r["success"] for r in records)
        return {"n_tasks": len(records),
                "success": {"n": k, "rate": k / len(records), "low": 0.0, "high": 1.0},
                "mean_final_error": float(np.mean([r["final_error"] for r in records]))}

    def arrays(self, runs: Sequence[Any], tasks: TaskSet, idx: np.ndarray
               ) -> dict[str, np.ndarray]:
        return {"states": np.stack([r.x for r in runs])}

    def metrics_extra(self) -> dict[str, Any]:
        return {}

    @classmethod
    def section(cls, results: Any, runs: Mapping[str, Mapping[str, np.ndarray]],
                times: Mapping[str, Mapping[str, Any]]) -> list[Item]:
        best = max(results.order, key=lambda n: results.controllers[n].subsets["all"].success.n)
        return [Paragraph(f"Toy: {results.controllers[best].label} reaches the most targets."),
                SolveTimes("toy solve times")]


class _P:
    """P on the position with velocity damping 2 sqrt(k): a stateless feedback."""

    def __init__(self, k: float) -> None:
        self.k = k

    def reset(self) -> None:
        pass

    def control(self, x: np.ndarray, target: Any) -> float:
        return float(np.clip(self.k * (float(target) - x[0]) - 2 * np.sqrt(self.k) * x[1],
                             -1.0, 1.0))


# --- registering them at runtime and running the closed loop --------------------------------


@pytest.fixture
def registered(monkeypatch: pytest.MonkeyPatch) -> None:
    """The two registry lines a new controller and a new task add."""
    import koopcli.control.controllers as controllers
    import koopcli.systems as systems

    here = __name__
    monkeypatch.setattr(controllers, "CONTROLLERS", controllers.CONTROLLERS | Registry(
        {"bang": f"{here}:BangKind"}))
    monkeypatch.setattr(systems, "TASKS", systems.TASKS | Registry({"toy": f"{here}:ToyTask"}))


def _exact_model() -> Any:
    from koopcli.models.base import LinearKoopman
    from koopcli.observables.identity import IdentityLift

    K = np.array([[1.0, DT], [0.0, 1.0]])
    B = np.array([[0.5 * DT * DT], [DT]])
    return LinearKoopman(K, np.eye(2), IdentityLift(2), B)


def _toy_task() -> Any:
    from koopcli.systems import get_task

    cls = get_task("toy")
    assert cls is ToyTask
    return cls(ToyConfig(), ToySystem(), dt=DT, entry="toy", streams=Streams(3, "toy"))


def _validation(model: Any) -> Any:
    from koopcli.control.runner import Validation

    u = np.random.default_rng(0).uniform(-1, 1, (2, 10, 1))
    x = model.rollout(np.zeros((2, 2)), 10, u)
    return Validation(x, u, np.arange(11) * DT)


def test_a_registered_controller_and_task_run_through_the_closed_loop(registered: None
                                                                      ) -> None:
    from koopcli.control.runner import run_task
    from koopcli.control_schema import parse_control_metrics
    from koopcli.metrics import json_safe

    model = _exact_model()
    task = _toy_task()
    written: dict[str, dict[str, np.ndarray]] = {}
    lines: list[str] = []
    out = run_task(task, {"exact": model}, _validation(model),
                   write=lambda spec, arrays: written.__setitem__(spec.name, arrays),
                   say=lines.append)
    # the task's role order, then the new kind's role (not in it) at the end
    assert [s.name for s in out.lineup] == ["passive", "p", "koopman_mpc_exact", "bang"]
    assert set(written) == set(out.metrics["order"]) and written["bang"]["states"].shape == (
        6, 61, 2)
    assert lines[0] == "tuning the P gain on 3 tasks (3 gains)"
    ctrl = out.metrics["controllers"]
    assert ctrl["bang"]["kind"] == "bang" and ctrl["bang"]["colour"] == "tab:pink"
    assert ctrl["koopman_mpc_exact"]["subsets"]["all"]["success"]["n"] == 6  # exact model
    assert ctrl["passive"]["subsets"]["all"]["success"]["n"] == 0  # nothing moves
    assert out.metrics["models"]["exact"]["controller"] == "koopman_mpc_exact"
    assert out.metrics["gain"] == {"k": task.gain}
    # the declared family: the MPC against the best baseline (no ceiling, no yardstick)
    family = out.metrics["comparisons"]["family"]
    best = "p" if ctrl["p"]["subsets"]["all"]["success"]["n"] > 0 else "passive"
    assert [(c["a"], c["b"], c["contrast"]) for c in family] == [
        ("koopman_mpc_exact", best, "vs best baseline")]
    assert len(out.metrics["comparisons"]["all_pairs"]) == 6  # 4 choose 2
    mpc_vs_passive = next(c for c in out.metrics["comparisons"]["all_pairs"]
                          if {c["a"], c["b"]} == {"passive", "koopman_mpc_exact"})
    assert mpc_vs_passive["b01"] + mpc_vs_passive["b10"] == 6
    assert mpc_vs_passive["p_value"] == pytest.approx(2 * 0.5 ** 6)
    # the schema of the registered task reads it (the stage adds the provenance)
    body = json_safe({"entry": "toy", "params": ToyConfig().model_dump(mode="json"), "seed": 3,
                      "inputs": {}, "fingerprint": "f"} | out.metrics)
    results = parse_control_metrics(body)
    assert isinstance(results, ToyResults)
    assert results.headline()[-1] == "bang success " + (
        f"{ctrl['bang']['subsets']['all']['success']['n']}/6")
    assert results.names("model") == ["koopman_mpc_exact"] and results.ceiling() is None


def test_the_report_renders_a_registered_task_from_its_schema(registered: None) -> None:
    from koopcli.control.runner import run_task
    from koopcli.control_schema import parse_control_metrics
    from koopcli.metrics import json_safe
    from koopcli.report.control import comparisons, render
    from koopcli.report.document import Document

    model = _exact_model()
    task = _toy_task()
    out = run_task(task, {"exact": model}, _validation(model))
    results = parse_control_metrics(json_safe(
        {"entry": "toy", "params": {}, "seed": 3, "inputs": {}, "fingerprint": "f"}
        | out.metrics))
    doc = Document("t")
    render(doc, results, ToyTask.section(results, {}, {}), {})
    comparisons(doc, results)
    md = doc.to_markdown()
    n = {name: results.controllers[name].subsets["all"].success.n for name in results.order}
    first_best = next(name for name in results.order if n[name] == max(n.values()))
    assert f"Toy: {results.controllers[first_best].label} reaches the most targets." in md
    assert "Solve times not recorded on this machine." in md
    assert "vs best baseline" in md and "Bang (saturated PD)" in md


def test_an_unregistered_task_and_a_model_nobody_plans_are_refused(registered: None) -> None:
    from koopcli.control.controllers import lineup
    from koopcli.control_schema import parse_control_metrics
    from koopcli.errors import ArtefactError
    from koopcli.systems import get_task

    with pytest.raises(KeyError, match=r"unknown control task 'nosuch'; choose one of "
                                       r"\['block', 'peg', 'peg_contact', 'toy'\]"):
        get_task("nosuch")
    with pytest.raises(ArtefactError, match="unknown control task 'nosuch'"):
        parse_control_metrics({"task": "nosuch"})

    class Odd:
        kind = "odd"

    with pytest.raises(ValueError, match="no MPC plans with a 'odd' model"):
        lineup(_toy_task(), {"exact": _exact_model(), "odd": Odd()})


def test_task_systems_name_each_tasks_own_system() -> None:
    from koopcli.systems import TASK_SYSTEMS, TASKS

    assert set(TASK_SYSTEMS) == set(TASKS)
    for name, system in TASK_SYSTEMS.items():
        assert TASKS[name].system == system, name


def test_validating_one_stage_imports_no_control_task() -> None:
    """A stage that reads no control block loads no task (and no system) it does not run."""
    import subprocess
    import sys

    code = ("import sys; from koopcli.stages import contract; "
            "contract.load('train', __import__('pathlib').Path('params.yaml'), 'block', 'rbf'); "
            "print(sorted(m for m in sys.modules if m.startswith('koopcli.systems.peg') "
            "or m.endswith('insertion') or m.endswith('tracking')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=__import__("pathlib").Path(__file__).parents[1])
    assert out.stdout.strip() == "[]", out.stdout
