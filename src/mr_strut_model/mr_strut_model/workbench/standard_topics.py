"""A run from a bag's standard-message topics, for bags that carry no ``daq/frames``.

The topics besides the DAQ blocks (docs/formats.md) are standard ROS messages, and a recorder that does
not know ``daq/frames`` (another lab's rig, a ``ros2 bag record`` of selected topics) may keep
only those:

* ``joint_states`` (sensor_msgs/JointState, joint ``strut``): the time base (header stamps),
  position x [m], velocity [m/s] when the messages carry one, effort = force [N] when they do;
* ``pressure/fluid``, ``pressure/gas`` (sensor_msgs/FluidPressure): absolute Pa, as the message
  defines; converted to the workbench's gauge Pa with the standard atmosphere ``P_ATM_PA``
  (what the hw node adds when it publishes); taken at the joint-state stamps (the same stamps
  when one DAQ sample feeds all three messages, else linear interpolation in time);
* ``current/command`` (std_msgs/Float64, no stamp): the commanded current [A], held from each
  command's receive time to the next, matched to the joint states by *their* receive times
  (one clock, the recorder's, whatever clock the stamps were taken on); 0 A before the first
  command, the fail-safe current.  A current-controlled amplifier follows its demand within
  its bandwidth (the paper's Kepco BOP), so the command stands in for the coil current the DAQ
  would have measured; the run's metadata says so (``current_from_command``).

Samples of the joint states outside the span the pressure topics cover are dropped (no
extrapolation).  Anything missing or ambiguous is refused with one line naming the bag and the
topic.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..dataset import TestRun, estimate_velocity

P_ATM_PA = 101325.0  # standard atmosphere [Pa]: FluidPressure absolute -> gauge (docs/model.md section 2)
JOINT = "strut"
ROLES = ("joint_states", "pressure/fluid", "pressure/gas", "current/command")


class TopicsError(ValueError):
    """The bag's standard topics cannot make a run; one line naming the bag and the topic."""


def frames_topics(topics: dict[str, Any]) -> list[str]:
    """The bag's ``daq/frames`` topics (any namespace), sorted: the workbench's first choice."""
    return sorted(t for t in topics if t.rstrip("/").endswith("daq/frames"))


def find_topics(topics: dict[str, Any], where: str) -> dict[str, str] | None:
    """{role: topic name} for ROLES (a topic plays a role when its name ends with it), None when
    the bag has none of them; refuses a bag that has some but not all, or one role twice."""
    found = {role: sorted(t for t in topics if t.rstrip("/").endswith(role)) for role in ROLES}
    if not any(found.values()):
        return None
    missing = [role for role, names in found.items() if not names]
    if missing:
        raise TopicsError(f"{where}: no daq/frames topic, and no {', '.join(missing)} topic to build the run "
                          f"from the standard topics (has {', '.join(sorted(topics))})")
    twice = {role: names for role, names in found.items() if len(names) > 1}
    if twice:
        role, names = next(iter(twice.items()))
        raise TopicsError(f"{where}: several {role} topics ({', '.join(names)}): cannot tell which is the strut's")
    return {role: names[0] for role, names in found.items()}


def _gauge_at(where: str, topic: str, batch: Any, t_ns: np.ndarray) -> np.ndarray:
    """A FluidPressure topic (two or more messages) as gauge Pa at the stamps t_ns (inside its span)."""
    s = batch.stamp_ns
    if np.any(np.diff(s) <= 0):
        raise TopicsError(f"{where}: {topic}: header stamps do not increase")
    p = batch.fluid_pressure_pa
    if not np.all(np.isfinite(p)):
        raise TopicsError(f"{where}: {topic}: message {int(np.argmin(np.isfinite(p)))} is not finite")
    if s.size == t_ns.size and np.array_equal(s, t_ns):
        return p - P_ATM_PA
    return np.interp((t_ns - s[0]).astype(float), (s - s[0]).astype(float), p) - P_ATM_PA


def run_from_topics(bag: Any, names: dict[str, str], where: str, name: str, meta: dict[str, object],
                    kind: str | None) -> TestRun:
    """The run the standard topics ``names`` (from :func:`find_topics`) of an open bag hold."""
    arrays = bag.load_arrays(list(names.values()))
    js = arrays[names["joint_states"]]
    topic = names["joint_states"]
    if len(js) < 2:
        raise TopicsError(f"{where}: {topic} holds {len(js)} messages")
    if JOINT in js.names:
        j = js.names.index(JOINT)
    elif len(js.names) == 1:
        j = 0
    else:
        raise TopicsError(f"{where}: {topic}: no joint named '{JOINT}' among {', '.join(js.names) or 'none'}")
    if js.position_m.shape[1] <= j:
        raise TopicsError(f"{where}: {topic}: the messages carry no position")
    t_ns = js.stamp_ns
    pf_b, pg_b = arrays[names["pressure/fluid"]], arrays[names["pressure/gas"]]
    for role, b in (("pressure/fluid", pf_b), ("pressure/gas", pg_b)):
        if len(b) < 2:
            raise TopicsError(f"{where}: {names[role]} holds {len(b)} messages")
    lo = max(pf_b.stamp_ns[0], pg_b.stamp_ns[0])
    hi = min(pf_b.stamp_ns[-1], pg_b.stamp_ns[-1])
    keep = (t_ns >= lo) & (t_ns <= hi)
    if keep.sum() < 2:
        raise TopicsError(f"{where}: {names['pressure/fluid']} and {names['pressure/gas']} do not cover "
                          f"the stamps of {topic}")
    t_ns = t_ns[keep]
    p_fluid = _gauge_at(where, names["pressure/fluid"], pf_b, t_ns)
    p_gas = _gauge_at(where, names["pressure/gas"], pg_b, t_ns)
    cmd = arrays[names["current/command"]]
    k = np.searchsorted(cmd.timestamps_ns, js.timestamps_ns[keep], side="right") - 1
    current = np.where(k >= 0, cmd.value[np.maximum(k, 0)], 0.0) if len(cmd) else np.zeros(t_ns.size)
    t = (t_ns - t_ns[0]).astype(float) * 1e-9
    x = js.position_m[keep, j].astype(float)
    vel = js.velocity_m_s[keep, j].astype(float) if js.velocity_m_s.shape[1] > j else None
    force = js.effort_n[keep, j].astype(float) if js.effort_n.shape[1] > j else None
    meta = dict(meta)
    meta.update({"topic": topic, "start_time_s": float(t_ns[0]) * 1e-9, "current_from_command": True,
                 "standard_topics": dict(names)})
    if vel is None:
        meta["velocity_estimated"] = True
        vel = estimate_velocity(t, x)
    return TestRun(name, t, x, vel, current, p_fluid, p_gas, force, current.copy(), kind, meta)
