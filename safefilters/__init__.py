"""safefilters: batch-first safety filters behind one interface (numpy in, numpy out, a report per item).

The filters here need numpy, scipy, osqp and casadi only: the SSA (`SSAFilter`), the CBF-QP and HOCBF
(`CBFFilter`, `HOCBFFilter`), the predictive filter (`PredictiveSafetyFilter`), the value-threshold
filter, the actuator box, the hybrid switch, the QP layer and the control-affine systems. torch is
needed only by `safefilters.arm_torch` (batched arm simulation) and
`safefilters.computed_torque.torch_computed_torque`; cvxpy only by the SSA's cvxpy twin
(`safefilters.ssa_cvxpy`, `pip install 'slide-safefilters[cvxpy]'`); gymnasium only by
`safefilters.gym`. None of them is imported here.

`import safefilters` loads the interface, the value filter and the hybrid switch (numpy only); the
other names below load their module on first use (PEP 562), so that the import stays fast while the
QP back ends (scipy, osqp) and CasADi wait until a filter that uses them is built.
"""

from __future__ import annotations

from .hybrid import HybridSwitch, SwitchConfig
from .interface import (
    STATUS_CLIPPED,
    STATUS_FAILED,
    STATUS_FALLBACK,
    STATUS_PASSTHROUGH,
    STATUS_RELAXED,
    STATUS_SEVERITY,
    STATUS_SOLVED,
    ActuatorBoxFilter,
    Controller,
    Filtered,
    FilterReport,
    SafetyFilter,
    chain,
)
from .lazy import lazy_attributes
from .value_filter import ValueFilterConfig, ValueThresholdFilter

# name -> the submodule that defines it, imported when the name is first read
_LAZY = {
    "ArmParams": "arm",
    "CasadiArm": "arm",
    "SSAConfig": "ssa",
    "SSAFilter": "ssa",
    "CapsulePairIndex": "ssa_index",
    "IndexTerms": "ssa_index",
    "HalfPlaneQP": "qp",
    "QPSettings": "qp",
    "MappedFunction": "casadi_map",
    "segment_distance": "geometry",
    "capsule_distance": "geometry",
    # the control-affine systems (safefilters.systems)
    "ControlAffineSystem": "systems",
    "SymbolicDynamics": "systems",
    "SymbolicSystem": "systems",
    "check_box": "systems",
    "CircularObstacles": "systems",
    "DoubleIntegrator": "systems",
    "Unicycle": "systems",
    "ArmPairSystem": "systems",
    "ArmPairIndex": "systems",
    "ArmIndexBarrier": "systems",
    "ArmDistanceBarrier": "systems",
    "DISTANCE_INDEX_K": "systems",
    # model-based filters on those systems: one row-based QP filter, a safety index's SSA, barriers, CBF-QP, HOCBF
    "ConstraintRows": "row_filter",
    "QPFilterConfig": "row_filter",
    "RowQPFilter": "row_filter",
    "SafetyIndexConfig": "safety_index",
    "SymbolicSafetyIndex": "safety_index",
    "index_ssa_filter": "safety_index",
    "BarrierTerms": "barriers",
    "FunctionBarrier": "barriers",
    "SymbolicBarrier": "barriers",
    "CBFConfig": "cbf",
    "CBFFilter": "cbf",
    "HOCBFConfig": "cbf",
    "HOCBFFilter": "cbf",
    # the predictive safety filter (MPSF) and its models
    "MPSFConfig": "mpsf",
    "PredictiveSafetyFilter": "mpsf",
    "PredictiveModel": "mpsf",
    "IpoptPredictiveFilter": "mpsf",
    "model_from_system": "mpsf_models",
}

__all__ = [
    "__version__",
    # the interface
    "Controller",
    "SafetyFilter",
    "FilterReport",
    "Filtered",
    "chain",
    "ActuatorBoxFilter",
    "STATUS_PASSTHROUGH",
    "STATUS_CLIPPED",
    "STATUS_SOLVED",
    "STATUS_RELAXED",
    "STATUS_FALLBACK",
    "STATUS_FAILED",
    "STATUS_SEVERITY",
    # filters that load with the package
    "ValueFilterConfig",
    "ValueThresholdFilter",
    "SwitchConfig",
    "HybridSwitch",
    # loaded on first use
    *_LAZY,
]


__getattr__, __dir__ = lazy_attributes(__name__, _LAZY, globals())
