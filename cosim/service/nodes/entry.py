"""A node as a process of its own, entered the same way whether ``cosim run`` forked it (with
the Scenario object) or a user started ``cosim plant | controller | record``."""
from __future__ import annotations

from collections.abc import Callable, Mapping

from cosim.service.nodes import common, controller, plant, recorder
from cosim.service.nodes.common import NodeConfig
from cosim.service.reports import ReportWriter
from cosim.service.transport import choose_runtime

#: Node name -> its module (each with ``run(config)`` and ``enter_process()``).
MODULES = {plant.NAME: plant, controller.NAME: controller, recorder.NAME: recorder}


def node_process(name: str, config: NodeConfig, reports: ReportWriter | None = None,
                 progress: Callable[[Mapping[str, float]], None] | None = None) -> int:
    """Make this process node ``name``, run it and report its result; the exit status.

    Parameters
    ----------
    name : str
        ``"plant"``, ``"controller"`` or ``"recorder"``.
    config : NodeConfig
    reports : ReportWriter, optional
        Where ``cosim run`` reads the result (and the recorder's progress); without it the
        result is printed on stdout (:func:`cosim.service.nodes.common.report`).
    progress : callable, optional
        Without ``reports``: the recorder's progress goes here.

    Returns
    -------
    int
        0 if the run completed, else 1 (the reason printed on stderr).
    """
    module = MODULES[name]
    choose_runtime(config.scenario.mode == "realtime")  # before the node's first zenoh session
    module.enter_process()
    if name == recorder.NAME:
        result = recorder.run(config, progress=reports.progress if reports is not None else progress)
    else:
        result = module.run(config)
    if reports is None:
        return common.report(result)
    reports.result(result)
    return common.report_failure(result)
