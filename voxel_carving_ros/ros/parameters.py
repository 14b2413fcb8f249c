"""CarverParams as ROS parameters: declared with descriptors (doc, ranges, choices) from the dataclass.

Every field is declared with dynamic typing so that a YAML `voxel_size: 1` (an integer) is accepted
for a float, and every value is checked by CarverParams itself: a rejection always names the
parameter and the expected type, range or choices. Such an integer is stored as the double it means
(at start-up and on every set), so `ros2 param get` and other nodes read the field's type.
"""
from __future__ import annotations

import dataclasses

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import ParameterNotDeclaredException
from rclpy.parameter import Parameter

from ..params import CarverParams, ParamError, check_value

FIELDS = {f.name: f for f in dataclasses.fields(CarverParams)}


def _default(f):
    return f.default if f.default is not dataclasses.MISSING else f.default_factory()


def descriptor(f: dataclasses.Field) -> ParameterDescriptor:
    m = f.metadata
    doc = m["doc"]
    if m["choices"]:
        doc += f" (one of: {', '.join(m['choices'])})"
    doc += {"live": " [applied live]", "rebuild": " [applied by rebuilding the grid/synchroniser]",
            "restart": " [needs a restart]"}[m["apply"]]
    d = ParameterDescriptor(name=f.name, description=doc, dynamic_typing=True)
    default = _default(f)
    if isinstance(default, float) and m["lo"] is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(m["lo"]), to_value=float(m["hi"]), step=0.0)]
    elif isinstance(default, int) and not isinstance(default, bool) and m["lo"] is not None:
        d.integer_range = [IntegerRange(from_value=int(m["lo"]), to_value=int(m["hi"]), step=1)]
    return d


def coerce(name: str, value):
    """ROS parameter value -> the dataclass field's Python type (ints for floats, tuples to lists)."""
    default = _default(FIELDS[name])
    if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if isinstance(default, list):
        if value is None:
            return []
        return [float(v) if isinstance(v, int) and not isinstance(v, bool) else v for v in value]
    return value


def as_field_type(params: list[Parameter]) -> list[Parameter]:
    """A pre-set callback: an integer (or integer array) given for a float field becomes the double (array)
    it means, so the stored parameter has the field's type; anything else is passed on unchanged."""
    out = []
    for p in params:
        f = FIELDS.get(p.name)
        if f is not None and p.type_ in (Parameter.Type.INTEGER, Parameter.Type.INTEGER_ARRAY):
            value = coerce(p.name, p.value)
            if isinstance(value, float) or (isinstance(value, list) and value
                                            and all(isinstance(v, float) for v in value)):
                p = Parameter(p.name, value=value)
        out.append(p)
    return out


def declare(node) -> CarverParams:
    """Declare every CarverParams field on `node`; return the validated start-up values. Integers given
    for float fields are stored as doubles (as_field_type, also registered for every later set)."""
    node.add_pre_set_parameters_callback(as_field_type)
    values, retyped = {}, []
    overrides = getattr(node, "_parameter_overrides", {})  # --ros-args -p / --params-file values
    for name, f in FIELDS.items():
        default = _default(f)
        given = overrides.get(name)
        if given is not None and given.type_ != Parameter.Type.NOT_SET:
            # refused in the CLI's words before rclpy's descriptor check words it its own way
            check_value(f, coerce(name, given.value))
        p = node.declare_parameter(name, None if isinstance(default, list) else default, descriptor(f))
        values[name] = coerce(name, p.value if p.type_ != Parameter.Type.NOT_SET else default)
        check_value(f, values[name])
        if as_field_type([p])[0] is not p:
            retyped.append(p)
    params = CarverParams(**values).validate()
    if retyped:  # (before the node's own set callbacks exist: nothing but the type changes)
        node.set_parameters(retyped)
    return params


def check_change(current: CarverParams, params: list[Parameter]) -> tuple[SetParametersResult, CarverParams, set]:
    """Validate a set-parameters request: the result, the new CarverParams and what to rebuild."""
    changes, rebuild = {}, set()
    for p in params:
        f = FIELDS.get(p.name)
        if f is None:
            continue  # not ours (e.g. use_sim_time)
        value = coerce(p.name, p.value)
        try:
            check_value(f, value)
        except ParamError as e:
            return SetParametersResult(successful=False, reason=str(e)), current, set()
        if value == getattr(current, p.name):
            continue
        apply = f.metadata["apply"]
        if apply == "restart":
            reason = f"{p.name}: cannot change while running (restart the node with the new value)"
            return SetParametersResult(successful=False, reason=reason), current, set()
        if apply == "rebuild":
            rebuild.add("sync" if p.name in ("sync_slop", "camera_timeout", "degraded_mode", "queue_size")
                        else "grid")
        changes[p.name] = value
    try:
        new = dataclasses.replace(current, **changes).validate()
    except ParamError as e:
        return SetParametersResult(successful=False, reason=str(e)), current, set()
    return SetParametersResult(successful=True), new, rebuild


def _hints(node, names) -> list[str]:
    """Each name, with the closest parameter the node declared."""
    import difflib

    known = [p.name for p in node._parameters.values()]
    out = []
    for k in names:
        close = difflib.get_close_matches(k, known, n=1)
        out.append(f"{k} (did you mean {close[0]}?)" if close else k)
    return out


class NamesUndeclared:
    """Node mixin: rclpy's refusal of a runtime set of a parameter the node never declared, raised again
    naming it and the closest declared name (Jazzy's names none: 'undeclared parameter(s): []'); what
    is set and what is refused stays rclpy's. The parameter services call set_parameters_atomically."""

    def _named(self, parameter_list) -> ParameterNotDeclaredException:
        return ParameterNotDeclaredException(_hints(self, [p.name for p in parameter_list
                                                           if not self.has_parameter(p.name)]))

    def set_parameters_atomically(self, parameter_list):
        try:
            return super().set_parameters_atomically(parameter_list)
        except ParameterNotDeclaredException:
            raise self._named(parameter_list) from None

    def set_parameters(self, parameter_list):
        try:
            return super().set_parameters(parameter_list)
        except ParameterNotDeclaredException:
            raise self._named(parameter_list) from None


def refuse_undeclared(node) -> None:
    """Raise ParamError for overrides (-p, --params-file) of parameters the node never declared: rclpy
    drops them silently, so a typo (`resolutoin`) would run with the default. Call after declaring."""
    overrides = getattr(node, "_parameter_overrides", {})  # rclpy's: the -p and params-file values for this node
    extra = sorted(n for n in overrides if not node.has_parameter(n) and not n.startswith("qos_overrides."))
    if extra:
        raise ParamError(f"{node.get_name()}: unknown parameter(s) {', '.join(_hints(node, extra))}")


def usage(program: str, summary: str, extra: dict | None = None, names=None) -> str:
    """`PROGRAM --help`: how to run the node and every parameter it takes (extra: name -> (default, doc));
    names: only those of the CarverParams fields (the ones the node reads)."""
    rows = [(f.name, _default(f), f.metadata["doc"]) for f in FIELDS.values() if names is None or f.name in names]
    rows += [(name, default, doc) for name, (default, doc) in (extra or {}).items()]
    width = max(len(r[0]) for r in rows)
    lines = [f"usage: {program} [--ros-args [-p NAME:=VALUE ...] [--params-file FILE] [-r FROM:=TO ...]]", "",
             summary, "", "parameters (default; README has the ranges and which change live):"]
    lines += [f"  {name:<{width}}  {default!r:<14} {doc}" for name, default, doc in rows]
    return "\n".join(lines)
