"""The master, in OSP libcosim's shape: an execution, its algorithm, its observers.

An :class:`Execution` owns the clock (integer ns), the components and the connections
between their ports; its :class:`Algorithm` decides who steps when and when values pass
(:class:`FixedStep`, Jacobi or Gauss-Seidel, with a step multiple per component;
:class:`RealTime`, the same paced by the wall clock);
:class:`Observer` objects read the components after every step. The closed loop, the nodes
and a plant made of several FMUs are executions of this one master.
"""
from __future__ import annotations

from cosim.execution.algorithm import Algorithm, FixedStep
from cosim.execution.component import Component
from cosim.execution.connection import Connection
from cosim.execution.execution import Execution, Observer
from cosim.execution.realtime import RealTime, WallClock

__all__ = ["Algorithm", "Component", "Connection", "Execution", "FixedStep", "Observer", "RealTime", "WallClock"]
