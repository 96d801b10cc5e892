"""The QIF measurement plan: the ordered plan, one action group a station (the move, the registration and
its predicted uncertainty, the spheres then the points measured).
"""

from __future__ import annotations

import logging

from lrplan.assembly.program import Program
from lxml import etree

from .base import _Builder, _finite_attributes, fmt
from .header import _Ids

log = logging.getLogger(__name__)


def _plan(b: _Builder, root: etree._Element, program: Program, ids: _Ids) -> None:
    if not any(ids.sphere_items) and not any(ids.feature_items):
        return  # a plan needs at least one measuring step
    plan = b.sub(root, "Plan")
    instr_ids = [b.new_id() for _ in program.stations]
    wis = b.listed(plan, "WorkInstructions", len(program.stations))
    for st, wid in zip(program.stations, instr_ids, strict=True):
        ti = b.sub(wis, "TextInstruction", id=str(wid))
        b.attributes(ti, [("AttributeI1", "station", str(st.index)),
                          ("AttributeD1", "turntableAngleDeg", fmt(st.theta_deg)),
                          ("AttributeD1", "verticalAxisMm", fmt(st.z_mm)),
                          ("AttributeD1", "travelTimeS", fmt(st.travel_s)),
                          ("AttributeI1", "commonSpheres", str(len(st.common_spheres))),
                          ("AttributeD1", "registrationAreaMm2", fmt(st.registration_area_mm2)),
                          ("AttributeI1", "registrationDepth", str(int(st.registration_depth))),
                          *_finite_attributes((("registrationUncertaintyMm", st.registration_uncertainty_mm),
                                               ("registrationUK2WorstMm", st.registration_u_k2_worst_mm),
                                               ("registrationCondition", st.registration_condition)))])
        b.sub(ti, "TextInstruction",
              f"Station {st.index}: turn the table to {st.theta_deg!r} deg and move the laser radar to "
              f"z = {st.z_mm!r} mm; measure the tooling spheres and register "
              f"({len(st.common_spheres)} common), then measure the features.")
    methods = b.listed(plan, "ActionMethods", 1)
    m = b.sub(methods, "LaserRadarMeasureFeatureMethod", id=str(ids.method))
    b.ids(m, "ChosenResourceIds", [ids.laser])
    busy = []
    for st, wid, s_items, f_items in zip(program.stations, instr_ids, ids.sphere_items, ids.feature_items,
                                         strict=True):
        groups = [g for g in ([i for i, _ in s_items], [i for i, _, _ in f_items]) if g]
        if groups:
            busy.append((st, wid, groups))
    if len(busy) < len(program.stations):
        # QIF Steps need ≥ 1 element; a station that measures nothing has nothing to plan
        log.warning("QIF plan: %d station(s) measure nothing and are left out of the plan",
                    len(program.stations) - len(busy))
    plan_root = b.sub(plan, "OrderedPlanRoot")
    steps = b.listed(plan_root, "Steps", len(busy))
    for seq, (st, wid, groups) in enumerate(busy, start=1):
        npe = b.sub(steps, "NumberedPlanElement")
        b.sub(npe, "SequenceNumber", str(seq))
        grp = b.sub(npe, "OrderedActionGroup")
        b.ids(grp, "WorkInstructionIds", [wid])
        b.attributes(grp, [("AttributeI1", "station", str(st.index))])
        b.sub(b.sub(grp, "MeasureActionGroupFunction"), "MeasureActionGroupFunctionEnum", "SETUP_USAGE_GROUP")
        gsteps = b.listed(grp, "Steps", len(groups))
        for k, group in enumerate(groups, start=1):
            e = b.sub(gsteps, "NumberedPlanElement")
            b.sub(e, "SequenceNumber", str(k))
            msf = b.sub(e, "MeasureSpecifiedFeatures")
            b.sub(msf, "PreferredActionMethodId", str(ids.method))
            b.ids(msf, "PreferredResourceIds", [ids.laser])
            b.ids(msf, "FeatureItemIds", group)
