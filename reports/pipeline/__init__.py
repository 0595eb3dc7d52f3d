"""The suite as a pipeline of typed stages.

    load -> plan -> render ours -> references -> compare (gates) -> verdict -> outputs

Each stage is a module of plain functions over dataclasses: plan.py
(ScenePlan), ours.py (OursOutput), references.py (RefData), compare.py
(CompareOutput), verdict.py, outputs.py; model.py holds the results model
(SceneTask in, SceneResult out, SuiteResult for a run, Verdict). Executors
ship ``run_scene``: ``run_suite(tasks, executor=...)`` with any object that
has ``map(fn, tasks, on_result) -> results in task order``.
"""

from .model import EXIT_MEANING, REFERENCES, SceneResult, SceneTask, SuiteOptions, SuiteResult, Verdict, exit_status
from .run import Executor, ProcessPoolExecutor, SerialExecutor, load_tasks, run_scene, run_suite

__all__ = ["SceneTask", "SceneResult", "SuiteResult", "SuiteOptions", "Verdict", "REFERENCES", "EXIT_MEANING",
           "exit_status", "run_scene", "run_suite", "load_tasks", "Executor", "SerialExecutor",
           "ProcessPoolExecutor"]
