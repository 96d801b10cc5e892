"""QIF 3.0 measurement plan (``.qif``): features, laser radar, per-station best fits, ordered plan.

Structure (QIF 3.0.0, namespace http://qifstandards.org/xsd/qif3; see docs/formats.md, QIF):

- FileUnits: mm and degrees.
- CoordinateSystems: one per station — NominalTransform = the table pose R(θ) about the
  table axis (table frame → cell frame), AlignmentOperations/BestFit on the ACTUAL sphere
  FeatureItems measured at that station (the ≥ N_s common ones are the registration).
- MeasurementResources: the turntable + track as a Fixture with attributes (QIF has no
  turntable for a laser radar), the sensor as MeasurementDevices/LaserRadar.
- Product: one Part listing every feature nominal.
- Features: a PointFeatureDefinition per feature with one PointFeatureNominal per point
  ("name" or "name#k"), a SphereFeatureDefinition (Diameter = 2 R) and SphereFeatureNominal
  per tooling sphere, and FeatureItems: one PointFeatureItem per measured point and one
  SphereFeatureItem per (station, sphere) measurement. Unreached items keep their nominal
  with an AttributeStr "unreached" = reason and get no item.
- Plan: an OrderedPlanRoot, per station an OrderedActionGroup (SETUP_USAGE_GROUP) whose
  TextInstruction carries the move (AttributeD1 turntableAngleDeg / verticalAxisMm /
  travelTimeS) and the registration (AttributeI1 commonSpheres / registrationDepth,
  AttributeD1 registrationAreaMm2, and the predicted registrationUncertaintyMm (the 95 %
  radius of the transform's displacement at the part's worst point) /
  registrationUK2WorstMm (k = 2 along the worst direction there) / registrationCondition
  when finite; feature items carry u95Mm (the 95 % radius of the 3-D position error) /
  uK2WorstMm (2·√λ_max, k = 2 along the worst direction) / normalU95Mrad / budgetMm (the
  bound on u95Mm) likewise: QIF's attributes are its place for such figures); step 1
  MeasureSpecifiedFeatures on the sphere items, step 2 on the point items.

What the XSD does not check is checked by :func:`check_document` before writing: every
@n equals its child count, idMax ≥ every id, Normal/direction vectors are unit length, and
every FeatureItemIds/PreferredResourceIds Id names an existing element of the right kind.
QPId is a uuid5 of the program's JSON, so the same program always gives the same file.

The parts: :mod:`.base` (namespaces, formatting, the element builder, units, shape families),
:mod:`.header` (QPId, ids, external references, coordinate systems, resources, product), :mod:`.features`
(feature definitions, nominals, items), :mod:`.characteristics` (standards, datums, characteristics),
:mod:`.plan` (the ordered plan), :mod:`.schema` (:func:`check_document`, :func:`load_schema`) and
:mod:`.document` (:func:`to_element`, :func:`dumps`, :func:`write`). This package registers the format
and offers their names.
"""

from __future__ import annotations

from lrplan.exporters import Format, register_format

from .base import _Q as _Q
from .base import LRPLAN_QIF_NAMESPACE as LRPLAN_QIF_NAMESPACE
from .base import QIF_NS as QIF_NS
from .base import QIF_SHAPE as QIF_SHAPE
from .base import UNIT_TOLERANCE as UNIT_TOLERANCE
from .base import XMLDSIG_NS as XMLDSIG_NS
from .base import XSD_NS as XSD_NS
from .base import _Builder as _Builder
from .base import _finite_attributes as _finite_attributes
from .base import _unit as _unit
from .base import _units as _units
from .base import _v as _v
from .base import fmt as fmt
from .base import qif_family as qif_family
from .characteristics import STANDARDS_ORGANIZATIONS as STANDARDS_ORGANIZATIONS
from .characteristics import _characteristics as _characteristics
from .characteristics import _datum_definitions as _datum_definitions
from .characteristics import _datum_frames as _datum_frames
from .characteristics import _nominal_ids_by_name as _nominal_ids_by_name
from .characteristics import _standards as _standards
from .characteristics import _verbatim as _verbatim
from .characteristics import target_label as target_label
from .document import dumps as dumps
from .document import to_element as to_element
from .document import write as write
from .features import _beam_attributes as _beam_attributes
from .features import _feature_definition as _feature_definition
from .features import _feature_items as _feature_items
from .features import _features as _features
from .features import _nominal_attributes as _nominal_attributes
from .features import _point_name as _point_name
from .features import _point_nominals as _point_nominals
from .features import _shape_nominal as _shape_nominal
from .header import _UUID as _UUID
from .header import _assign_ids as _assign_ids
from .header import _assign_item_ids as _assign_item_ids
from .header import _comment_text as _comment_text
from .header import _coordinate_systems as _coordinate_systems
from .header import _external_references as _external_references
from .header import _Ids as _Ids
from .header import _left_out_comments as _left_out_comments
from .header import _product as _product
from .header import _qif_sources as _qif_sources
from .header import _resources as _resources
from .header import qpid as qpid
from .plan import _plan as _plan
from .schema import _COUNTED_CHILD as _COUNTED_CHILD
from .schema import check_document as check_document
from .schema import load_schema as load_schema

register_format(Format("qif", (".qif",), write, None,
                       "QIF 3.0 measurement plan (features, laser radar, plan)"))
