"""mjtrack's own MCAP message schemas (protobuf, package ``mjtrack``).

Foxglove's well-known schemas carry the 3D scene and the event log; these
carry the numbers, one message per tick per topic, with one array entry per
UAV (index = UAV id), so a log's size and read time grow with N x ticks and
not with the number of messages. In Foxglove's plot panel a field of UAV 2
is the message path ``/uavs/state.speed[2]``.

The classes are built at import from the field table below (no generated
code to keep in step); the writer embeds each schema's descriptor in the log,
so any protobuf reader decodes them without mjtrack.
"""

from __future__ import annotations

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

__all__ = ["UavStates", "TeamMetrics", "Links", "TargetState", "SCHEMAS", "UAV_FIELDS"]

_F = descriptor_pb2.FieldDescriptorProto
_DOUBLE, _UINT32, _BOOL = _F.TYPE_DOUBLE, _F.TYPE_UINT32, _F.TYPE_BOOL

#: name -> (type, repeated, description with unit). Order fixes field numbers: append only.
UAV_FIELDS = {
    "x": (_DOUBLE, "position x, m"),
    "y": (_DOUBLE, "position y, m"),
    "vx": (_DOUBLE, "velocity x, m/s"),
    "vy": (_DOUBLE, "velocity y, m/s"),
    "speed": (_DOUBLE, "speed p_v, m/s"),
    "heading": (_DOUBLE, "heading theta, rad (unwrapped)"),
    "a_cmd": (_DOUBLE, "commanded acceleration a_i over [t, t+T), m/s^2"),
    "w_cmd": (_DOUBLE, "commanded turn rate w_i over [t, t+T), rad/s"),
    "a": (_DOUBLE, "realised acceleration over [t-T, t], m/s^2 (0 at t=0)"),
    "w": (_DOUBLE, "realised turn rate over [t-T, t], rad/s (0 at t=0)"),
    "ux": (_DOUBLE, "planar acceleration command u_i x (Eq. 11), m/s^2"),
    "uy": (_DOUBLE, "planar acceleration command u_i y, m/s^2"),
    "est_x": (_DOUBLE, "estimate of target position x, m"),
    "est_y": (_DOUBLE, "estimate of target position y, m"),
    "est_vx": (_DOUBLE, "estimate of target velocity x, m/s"),
    "est_vy": (_DOUBLE, "estimate of target velocity y, m/s"),
    "cov": (_DOUBLE, "posterior covariance M_i, 16 per UAV, row-major, state [x y vx vy]"),
    "cov_trace": (_DOUBLE, "trace of M_i"),
    "z_x": (_DOUBLE, "measurement z_i x, m"),
    "z_y": (_DOUBLE, "measurement z_i y, m"),
    "r": (_DOUBLE, "measurement noise variance R_i (per axis), m^2"),
    "error": (_DOUBLE, "estimation error ||q_xi - q_hat_i||, m"),
    "degree": (_UINT32, "neighbour count |N_i|"),
    "saturated": (_BOOL, "an input limit was active"),
}

TEAM_FIELDS = {
    "mean_error": (_DOUBLE, "mean estimation error over UAVs, m"),
    "min_pair_distance": (_DOUBLE, "closest pair of UAVs, m"),
    "min_pair_i": (_UINT32, "first UAV of the closest pair"),
    "min_pair_j": (_UINT32, "second UAV of the closest pair"),
    "max_initial_link_distance": (_DOUBLE, "largest distance over the initial links, m"),
    "lambda2": (_DOUBLE, "algebraic connectivity of G(q); NaN where not sampled"),
    "n_links": (_UINT32, "links of G(q)"),
    "centre_target_distance": (_DOUBLE, "distance of the group centre from the target, m"),
    "saturated_count": (_UINT32, "UAVs with an active input limit"),
}

LINK_FIELDS = {
    "i": (_UINT32, "first UAV of each link (i < j)"),
    "j": (_UINT32, "second UAV of each link"),
    "distance": (_DOUBLE, "link length, m"),
    "initial": (_BOOL, "the link belongs to the initial graph G_0"),
}

TARGET_FIELDS = {
    "x": (_DOUBLE, "position x, m"),
    "y": (_DOUBLE, "position y, m"),
    "vx": (_DOUBLE, "velocity x, m/s"),
    "vy": (_DOUBLE, "velocity y, m/s"),
    "ax": (_DOUBLE, "acceleration w(k) x over [t, t+T), m/s^2"),
    "ay": (_DOUBLE, "acceleration w(k) y over [t, t+T), m/s^2"),
}

_MESSAGES = {
    # name: (fields, repeated)
    "UavStates": (UAV_FIELDS, True),
    "TeamMetrics": (TEAM_FIELDS, False),
    "Links": (LINK_FIELDS, True),
    "TargetState": (TARGET_FIELDS, False),
}


def _build():
    fdp = descriptor_pb2.FileDescriptorProto(name="mjtrack/messages.proto", package="mjtrack", syntax="proto3")
    for name, (fields, repeated) in _MESSAGES.items():
        msg = fdp.message_type.add(name=name)
        msg.field.add(name="t", number=1, type=_DOUBLE, label=_F.LABEL_OPTIONAL)  # simulation time, s
        for n, (fname, (ftype, _doc)) in enumerate(fields.items(), start=2):
            msg.field.add(name=fname, number=n, type=ftype,
                          label=_F.LABEL_REPEATED if repeated else _F.LABEL_OPTIONAL)
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fdp)
    return {name: message_factory.GetMessageClass(pool.FindMessageTypeByName(f"mjtrack.{name}"))
            for name in _MESSAGES}


SCHEMAS = _build()
UavStates = SCHEMAS["UavStates"]
TeamMetrics = SCHEMAS["TeamMetrics"]
Links = SCHEMAS["Links"]
TargetState = SCHEMAS["TargetState"]
