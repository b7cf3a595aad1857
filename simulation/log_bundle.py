"""Signals logged at one period through one Multiplexer and one VectorLogSink.

Every system in a diagram costs the simulator something at every step, whatever its rate
(measured on the case-study loop: a LogVectorOutput about 2 % of the plant-only floor, at
1 kHz or at 50 Hz alike), so the loop logs all the signals of one period through one
Multiplexer into one LogVectorOutput instead of one logger per signal. `LogBundle.read`
gives each signal's columns back by name: the same samples, at the same times, as a
logger of its own would have recorded.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import Context, DiagramBuilder, OutputPort
from pydrake.systems.primitives import LogVectorOutput, Multiplexer, VectorLogSink


class LogBundle:
    """Named vector output ports logged together every `period_s` seconds."""

    def __init__(self, name: str, period_s: float) -> None:
        self.name = name
        self.period_s = float(period_s)
        self.ports: dict[str, OutputPort] = {}
        self.columns: dict[str, slice] = {}
        self.every: dict[str, int] = {}
        self.sink: VectorLogSink | None = None

    def add(self, name: str, port: OutputPort, every: int = 1) -> None:
        """Log `port` (a vector output port, any size, 0 too) under `name`, keeping every
        `every`-th sample (from the first): a signal logged `every` times slower."""
        if int(every) < 1:
            raise ValueError(f"log bundle {self.name!r}: every must be >= 1, got {every}")
        if name in self.ports:
            raise ValueError(f"log bundle {self.name!r}: signal {name!r} added twice")
        if self.sink is not None:
            raise RuntimeError(f"log bundle {self.name!r} is built; cannot add {name!r}")
        self.ports[name] = port
        self.every[name] = int(every)

    def build(self, builder: DiagramBuilder) -> VectorLogSink:
        """Add the Multiplexer (one signal: none) and the logger to `builder`."""
        if not self.ports:
            raise ValueError(f"log bundle {self.name!r} has no signals")
        sizes = [port.size() for port in self.ports.values()]
        start = 0
        for name, size in zip(self.ports, sizes, strict=True):
            self.columns[name] = slice(start, start + size)
            start += size
        if len(sizes) == 1:
            source = next(iter(self.ports.values()))
        else:
            mux = builder.AddNamedSystem(f"log_{self.name}_mux", Multiplexer(sizes))
            for i, port in enumerate(self.ports.values()):
                builder.Connect(port, mux.get_input_port(i))
            source = mux.get_output_port()
        self.sink = LogVectorOutput(source, builder, self.period_s)
        self.sink.set_name(f"log_{self.name}")
        return self.sink

    def read(self, root_context: Context) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """{signal name: (sample times (T,), samples (T, size))} from the root context."""
        log = self.sink.FindLog(root_context)
        t, data = np.asarray(log.sample_times()), np.asarray(log.data()).T
        return {name: (t[::self.every[name]].copy(), np.array(data[::self.every[name], cols]))
                for name, cols in self.columns.items()}
