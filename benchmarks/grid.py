"""
Running ``reproduce.py``'s grid of runs: side by side on this machine (a process pool), or as Ray tasks on a local Ray
instance or a cluster (``--ray``). Either way a run is the same function with the same arguments and writes the same
JSON; failed runs are reported by name and the others go on; a run another invocation is training is skipped (it
finishes there); Ctrl-C (or SIGTERM) stops the runs in flight, which resume from their checkpoints the next time.
"""

import os
import signal
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import replace
from multiprocessing import get_context
from queue import Empty
from typing import Any

from checkpoints import RunInProgress

#: What installs Ray in the versions the grid is tested with (setup.cfg's ``ray`` extra)
RAY_INSTALL = 'pip install "sb3-srl[ray]"'
#: Seconds between two looks of the driver at the runs' progress
POLL_S = 2.0


class GridProgress:
    """
    One progress bar over the grid's primitive steps, with the runs done / running / failed / left (and skipped where
    another process trains a run) beside it and tqdm's ETA from the steps trained so far, and the log: each run's
    end, where it resumed and each evaluation of its learning curve, as the runs report them (:meth:`report`).

    :param budgets: Each run's name and its budget in primitive steps
    :param slots: How many run at once (the pool's jobs, the cluster's CPUs)
    :param log_path: The ``progress.log`` that records each run's evaluations and end
    :param desc: The bar's label
    """

    def __init__(self, budgets: dict[str, int], slots: int, log_path: str, desc: str):
        from tqdm.auto import tqdm

        self.budgets, self.steps = dict(budgets), dict.fromkeys(budgets, 0)
        self.slots, self.done, self.failed, self.skipped = max(1, slots), 0, 0, 0
        self.log = open(log_path, "a")
        # smoothing=0: the ETA from the average rate since the start, which the runs' pauses to evaluate cannot swing
        self.bar = tqdm(total=sum(self.budgets.values()), desc=desc, unit="step", unit_scale=True, smoothing=0)
        self._refresh()

    def _refresh(self) -> None:
        left = len(self.budgets) - self.done - self.failed - self.skipped
        counts = f"runs done {self.done}, running {min(self.slots, left)}, failed {self.failed}"
        self.bar.set_postfix_str(counts + (f", skipped {self.skipped}" if self.skipped else "") + f", left {left}")

    def say(self, message: str) -> None:
        """:param message: A line for the log and above the bar"""
        line = f"{time.strftime('%H:%M:%S')} {message}"
        print(line, file=self.log, flush=True)
        self.bar.write(line)

    def _advance(self, name: str, step: int) -> None:
        # Forward only: a message can arrive after its run's end was told
        step = min(step, self.budgets[name])
        if step > self.steps[name]:
            self.bar.update(step - self.steps[name])
            self.steps[name] = step

    def report(self, message: dict[str, Any]) -> None:
        """
        :param message: A run's progress, as :func:`progress_message` makes it: its primitive steps so far; at its
            start (``resumed``) the steps a checkpoint gave it, which count as done before this grid started; at an
            evaluation its returns
        """
        name, step = message["run"], int(message["step"])
        if name not in self.steps:
            return
        if message.get("resumed"):
            # Steps trained in an earlier sitting: done, but not by this grid, so not in its rate
            self.bar.initial += max(0, min(step, self.budgets[name]) - self.steps[name])
            # The bar takes those steps before it is drawn again: drawn between, it would show a negative rate
            self._advance(name, step)
            self.say(f"{name}: resumed at {step:,} of {self.budgets[name]:,} steps")
        evaluation = message.get("evaluation")
        if evaluation is not None:
            returns = ", ".join(f"{key} {value:,.0f}" for key, value in evaluation.items())
            self.say(f"{name}: {step:,} of {self.budgets[name]:,} steps, {returns}")
        self._advance(name, step)

    def drain(self, queue: Any) -> None:
        """:param queue: Where the runs put their progress (the pool's manager queue): report all it holds"""
        while True:
            try:
                message = queue.get_nowait()
            except Empty:
                return
            self.report(message)

    def finished(self, name: str, written: list[str] | None, error: BaseException | None = None) -> None:
        """
        :param name: The run
        :param written: The JSONs it wrote (None if it failed)
        :param error: Why it failed (:class:`~checkpoints.RunInProgress`: it was skipped)
        """
        if error is None:
            self.done += 1
            self._advance(name, self.budgets[name])
            self.say(f"done {name}: {', '.join(os.path.basename(path) for path in written or [])}")
        else:
            # The steps it will not train leave the total, so that the bar still ends full
            self.bar.total -= self.budgets[name] - self.steps[name]
            self.budgets[name] = self.steps[name]
            if isinstance(error, RunInProgress):
                self.skipped += 1
                self.say(f"skipped {name}: {error}")
            else:
                self.failed += 1
                self.say(f"FAILED {name}: {error!r}")
        self._refresh()
        self.bar.refresh()

    def close(self) -> None:
        self.bar.close()
        self.log.close()


def progress_message(run: str, step: int, resumed: bool = False, evaluation: dict[str, float] | None = None) -> dict[str, Any]:
    """
    What a run tells the driver's :class:`GridProgress` through its queue.

    :param run: The run's name
    :param step: Its primitive steps so far
    :param resumed: It starts from a checkpoint at ``step``
    :param evaluation: The returns of an evaluation at ``step``, by name
    """
    return {"run": run, "step": step, "resumed": resumed, "evaluation": evaluation}


@contextmanager
def interrupts_resume(progress: GridProgress, stop: Callable[[], None]) -> Iterator[None]:
    """
    Ctrl-C and SIGTERM: ``stop()`` the runs in flight (they resume from their checkpoints next time), keep what
    finished, and exit with status 130. A second signal (a scheduler's, the terminal's to the whole group) is ignored
    while stopping.

    :param progress: The grid's progress
    :param stop: Stops what is in flight
    """
    try:
        yield
    except KeyboardInterrupt:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        stop()
        progress.say("interrupted: started again, the same command resumes the unfinished runs")
        progress.close()
        print("interrupted: started again, the same command resumes the unfinished runs", file=sys.stderr)
        raise SystemExit(130) from None


def run_local(train: Callable[..., list[str]], specs: list[Any], jobs: int, progress: GridProgress) -> int:
    """
    :param train: The function that trains one run and writes its JSONs (``report``: where it puts its progress)
    :param specs: The runs
    :param jobs: Runs side by side, each in a fresh process
    :param progress: Where each run's progress and end are told (closed at the end)
    :return: How many runs failed
    """
    context = get_context("spawn")
    manager = context.Manager()  # its queue can be handed to the pool's processes as an argument
    queue = manager.Queue()
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=context)

    def stop() -> None:
        for process in list(getattr(pool, "_processes", {}).values()):
            process.terminate()
        pool.shutdown(wait=True, cancel_futures=True)
        manager.shutdown()

    with interrupts_resume(progress, stop):
        futures = {pool.submit(train, spec, report=queue): spec for spec in specs}
        pending = set(futures)
        while pending:
            finished, pending = wait(pending, timeout=POLL_S, return_when=FIRST_COMPLETED)
            progress.drain(queue)
            for future in finished:
                try:
                    progress.finished(futures[future].name, future.result())
                except Exception as error:  # one failed run must not stop the others
                    progress.finished(futures[future].name, None, error)
    pool.shutdown()
    manager.shutdown()
    progress.close()
    return progress.failed


def import_ray() -> Any:
    """:return: The ray module, or a clear error with the command that installs it"""
    try:
        import ray
    except ImportError:
        raise SystemExit(f"--ray needs Ray, which is not installed: {RAY_INSTALL}") from None
    return ray


def ray_run(train: Callable[..., list[str]], spec: Any, command: str, report: Any = None) -> dict[str, Any]:
    """
    One run on a Ray worker: trained in a folder of the worker's own, its results returned to the driver (the JSONs'
    content and the final model's bytes), so that a cluster needs no shared filesystem for results.

    :param train: reproduce.py's ``train_and_evaluate``
    :param spec: The run (its ``out`` is the driver's)
    :param command: The driver's command line, recorded in the JSON as a local run records its own
    :param report: Where the run puts its progress (:class:`RayProgressChannel`)
    :return: ``{"records": {file name: text}, "models": {path under --out: bytes}}``
    """
    with tempfile.TemporaryDirectory(prefix="sb3_srl_run_") as folder:
        # Checkpoints go where the driver would keep them: on a shared filesystem a run lost with its node resumes
        checkpoint_dir = spec.checkpoint_dir or os.path.join(spec.out, "models")
        local = replace(spec, out=folder, checkpoint_dir=checkpoint_dir)
        written = train(local, command=command, report=report)
        records = {}
        for path in written:
            with open(path) as f:
                records[os.path.basename(path)] = f.read()
        models = {}
        for name in ("final_model.zip", "best_model.zip"):
            path = os.path.join(folder, "models", spec.name, name)
            if os.path.isfile(path):
                with open(path, "rb") as f:
                    models[os.path.join("models", spec.name, name)] = f.read()
    return {"records": records, "models": models}


class ProgressMessages:
    """The Ray actor that keeps the runs' progress messages until the driver takes them."""

    def __init__(self) -> None:
        self.messages: list[dict[str, Any]] = []

    def put(self, message: dict[str, Any]) -> None:
        """:param message: A run's progress (:func:`progress_message`)"""
        self.messages.append(message)

    def take(self) -> list[dict[str, Any]]:
        """:return: The messages put since the last take, in the order each run put them"""
        messages, self.messages = self.messages, []
        return messages


class RayProgressChannel:
    """
    What a Ray task puts its progress into: a call to the :class:`ProgressMessages` actor that does not wait for its
    answer. A task that waits (``ray.get``, as ``ray.util.queue.Queue.put`` does) gives its CPUs back meanwhile, and
    Ray starts a pending run on them: more runs than CPUs.

    :param actor: The driver's :class:`ProgressMessages` actor
    """

    def __init__(self, actor: Any):
        self.actor = actor

    def put(self, message: dict[str, Any]) -> None:
        """:param message: A run's progress, sent without waiting"""
        self.actor.put.remote(message)


def run_ray(
    train: Callable[..., list[str]], specs: list[Any], address: str | None, progress_factory: Callable[[int], GridProgress]
) -> int:
    """
    Every run as one Ray task (a CPU per torch thread of the run): on a local Ray instance of this machine's cores (``address``
    None), or on the cluster at ``address`` (``"auto"``: the one this node belongs to). Results come back to the driver,
    which writes them under each run's ``out`` as they finish. A node lost is retried by Ray (``max_retries``); a run's
    own exception is not retried.

    :param train: reproduce.py's ``train_and_evaluate``
    :param specs: The runs
    :param address: The cluster, or None for a local instance
    :param progress_factory: Makes the progress bar, given the cluster's CPUs
    :return: How many runs failed
    """
    ray = import_ray()
    benchmarks = os.path.dirname(os.path.abspath(__file__))
    # The workers import this folder's modules (reproduce, checkpoints) as the driver does
    python_path = os.pathsep.join(filter(None, [benchmarks, os.environ.get("PYTHONPATH")]))
    init: dict[str, Any] = {"runtime_env": {"env_vars": {"PYTHONPATH": python_path}}, "log_to_driver": False}
    if address is None:
        # Ray starts its workers at niceness 15, so beside any other busy process (the driver's, another pool's) the
        # runs would crawl; a local instance runs them at the priority a --jobs pool has
        init["_system_config"] = {"worker_niceness": 0}
    # "local": a new instance of this machine's own, whatever cluster RAY_ADDRESS or an earlier `ray start` names
    ray.init(address="local" if address is None else address, **init)
    task = ray.remote(num_cpus=1, max_retries=3, retry_exceptions=False)(ray_run)
    command = " ".join([sys.executable, *sys.argv])
    progress = progress_factory(int(ray.cluster_resources().get("CPU", 1)))
    messages = ray.remote(num_cpus=0)(ProgressMessages).remote()  # an actor that holds no CPU a run could use
    channel = RayProgressChannel(messages)
    pending = {task.options(num_cpus=spec.torch_threads).remote(train, spec, command, channel): spec for spec in specs}

    def stop() -> None:
        for ref in pending:
            ray.cancel(ref, force=True)
        ray.shutdown()

    with interrupts_resume(progress, stop):
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=POLL_S)
            for message in ray.get(messages.take.remote()):
                progress.report(message)
            for ref in ready:
                spec = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except Exception as error:  # RayTaskError: the run's own exception, by name
                    progress.finished(spec.name, None, getattr(error, "cause", None) or error)
                    continue
                written = []
                for relative, data in result["models"].items():
                    os.makedirs(os.path.dirname(os.path.join(spec.out, relative)), exist_ok=True)
                    with open(os.path.join(spec.out, relative), "wb") as f:
                        f.write(data)
                for name, text in result["records"].items():
                    path = os.path.join(spec.out, name)
                    with open(path + ".tmp", "w") as f:
                        f.write(text)
                    os.replace(path + ".tmp", path)  # a run is finished only once its JSON is complete
                    written.append(path)
                progress.finished(spec.name, written)
    progress.close()
    ray.shutdown()
    return progress.failed
