"""The daemon's timing and fault counters and the table's physical signals in the Prometheus
text exposition format.

Served (opt-in, ``avis run --metrics ADDR``) by the web process at ``/metrics`` through
prometheus_client, from the status snapshot that process polls over the control socket, so a
scrape costs the loop nothing. Units follow Prometheus conventions (seconds, ``_total`` for
counters). ``avis_up`` is 0 when the snapshot is older than ``stale_s`` (daemon unreachable).

The physical signals (:mod:`avis.runtime.service.signals`: plate rms by band, forces, the
isolation figures of the online transmissibility) come in the source's extra dict under
``signals`` when the web process reads the tap; the forces of the status are always there.
"""
from __future__ import annotations

import time
from typing import Any, Iterator

from prometheus_client import CollectorRegistry, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

from avis.runtime.service.signals import ISOLATION_BAND_HZ, Signals, band_label

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"


def _us(value: Any) -> float:
    return float("nan") if value is None else float(value) * 1e-6


class StatusCollector(Collector):
    """Collects from ``source()``: ``(status dict or None, monotonic time it was taken,
    extra dict)``; extra carries the web process's own counters (stream rows lost)."""

    def __init__(self, source: Any, stale_s: float = 2.0) -> None:
        self.source = source
        self.stale_s = stale_s

    def collect(self) -> Iterator[Metric]:
        st, taken, extra = self.source()
        fresh = st is not None and time.monotonic() - taken <= self.stale_s
        up = GaugeMetricFamily("avis_up", "1 when the daemon answered its control socket within the last seconds")
        up.add_metric([], 1.0 if fresh else 0.0)
        yield up
        lost = CounterMetricFamily("avis_stream_lost_rows", "tap rows the live view could not read in time")
        lost.add_metric([], float(extra.get("lost_rows", 0)))
        yield lost
        if st is None:
            return
        t = st.get("timing") or {}
        sup = st.get("supervisor") or {}
        lim = st.get("limits") or {}
        counters = (
            ("avis_ticks", "loop ticks executed", st.get("tick", 0)),
            ("avis_overruns", "ticks that ended after the next deadline", t.get("overruns", 0)),
            ("avis_skipped_slots", "deadlines skipped after overruns", t.get("skipped_slots", 0)),
            ("avis_faults", "supervisor faults raised (latched or counted while latched)", sup.get("faults_total", 0)),
            ("avis_saturated_ticks", "ticks with a force clipped at the limit", lim.get("saturated_ticks", 0)),
            ("avis_slewed_ticks", "ticks with a force step cut by the slew limit", lim.get("slewed_ticks", 0)),
            ("avis_recording_dropped_rows", "recording rows dropped on a full ring",
             (st.get("recording") or {}).get("dropped_rows", 0)),
        )
        for name, doc, value in counters:
            c = CounterMetricFamily(name, doc)
            c.add_metric([], float(value or 0))
            yield c
        gauges = (
            ("avis_lateness_p50_seconds", "wake-up lateness, median over the timing window", t.get("lateness_p50_us")),
            ("avis_lateness_p99_seconds", "wake-up lateness, 99th percentile over the window", t.get("lateness_p99_us")),
            ("avis_lateness_max_seconds", "largest wake-up lateness since start", t.get("max_lateness_us")),
            ("avis_exec_p50_seconds", "tick execution time, median over the window", t.get("exec_p50_us")),
            ("avis_exec_p99_seconds", "tick execution time, 99th percentile over the window", t.get("exec_p99_us")),
            ("avis_exec_max_seconds", "longest tick execution since start", t.get("max_exec_us")),
            ("avis_period_std_seconds", "standard deviation of the measured period", t.get("period_std_us")),
        )
        for name, doc, value in gauges:
            g = GaugeMetricFamily(name, doc)
            g.add_metric([], _us(value))
            yield g
        fault = st.get("fault")
        latched = GaugeMetricFamily("avis_fault_latched", "1 while a fault is latched (label: its code)",
                                    labels=["code"])
        latched.add_metric([fault["code"] if fault else ""], 1.0 if fault else 0.0)
        yield latched
        mode = GaugeMetricFamily("avis_mode_info", "the running mode and payload", labels=["mode", "payload"])
        mode.add_metric([str(st.get("mode")), str((st.get("payload") or {}).get("payload"))], 1.0)
        yield mode
        for name, doc, value in (("avis_uptime_seconds", "seconds since the daemon started", st.get("uptime_s")),
                                 ("avis_rate_hz", "loop rate", st.get("rate_hz"))):
            g = GaugeMetricFamily(name, doc)
            g.add_metric([], float(value or 0))
            yield g
        forces = GaugeMetricFamily("avis_force_newtons", "actuator force of the newest tick in the status",
                                   labels=["actuator"])
        for i, v in enumerate(st.get("forces_N") or ()):
            forces.add_metric([str(i + 1)], float("nan") if v is None else float(v))
        yield forces
        signals = extra.get("signals")
        if signals is not None:
            yield from physical(signals)


def physical(sig: Signals) -> Iterator[Metric]:
    """The physical signals' gauges (NaN where not measured yet)."""
    rms = GaugeMetricFamily("avis_plate_acceleration_rms_meters_per_second_squared",
                            "plate acceleration rms per sensor and band over the last seconds",
                            labels=["sensor", "band_hz"])
    for band, values in sig.plate_rms_m_per_s2.items():
        for i, v in enumerate(values):
            rms.add_metric([f"y{i + 1}", band_label(band)], v)
    yield rms
    frms = GaugeMetricFamily("avis_force_rms_newtons", "actuator force rms over the last seconds",
                             labels=["actuator"])
    for i, v in enumerate(sig.force_rms_N):
        frms.add_metric([str(i + 1)], v)
    yield frms
    iso_band = band_label(ISOLATION_BAND_HZ)
    families = (
        ("avis_transmissibility_band_db",
         "floor-to-plate transmissibility, mean over band_hz (log-frequency weighted), dB",
         lambda iso: iso.band_db, True),
        ("avis_transmissibility_coherence", "mean coherence of the transmissibility over band_hz",
         lambda iso: iso.coherence, True),
        ("avis_transmissibility_peak_db", "largest floor-to-plate transmissibility 1-200 Hz, dB",
         lambda iso: iso.peak_db, False),
        ("avis_transmissibility_peak_hz", "frequency of the largest transmissibility", lambda iso: iso.peak_hz, False),
        ("avis_transmissibility_segments", "averages behind the transmissibility estimate",
         lambda iso: float(iso.segments), False),
    )
    for name, doc, get, banded in families:
        g = GaugeMetricFamily(name, doc, labels=["side", "band_hz"] if banded else ["side"])
        for side, iso in sig.isolation.items():
            g.add_metric([side, iso_band] if banded else [side], get(iso))
        yield g


def exposition(source: Any, stale_s: float = 2.0) -> bytes:
    """The text exposition of one scrape."""
    registry = CollectorRegistry(auto_describe=False)
    registry.register(StatusCollector(source, stale_s))
    return generate_latest(registry)
