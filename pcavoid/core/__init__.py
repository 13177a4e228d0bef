"""The pure numpy core: sectors, P (eq. 1), kernels and Q (eqs. 2-7), decisions, summaries.

Nothing in this package imports an I/O, plotting or CLI library.
"""

from pcavoid.core.clearance import Alignment, clearance
from pcavoid.core.decision import DecisionBatch, decide
from pcavoid.core.engine import DEFAULT_MAX_CONFIGS, BatchResult, Config, Evaluator, FrameDetail, Settings
from pcavoid.core.kernels import KERNELS, Kernel, parse_kernel, register_kernel
from pcavoid.core.param_grid import check_grid_size, config_grid
from pcavoid.core.records import Scan, ScanBatch, batch_scans
from pcavoid.core.sectors import BinningPolicy, NoReturn, Reduction, SectorGrid, Unknown
from pcavoid.core.smoothing import Edge, KernelBank, kernel_bank, kernel_matrix, smooth
from pcavoid.core.summary import ConfigSummary, SummaryAccumulator

__all__ = [
    "DEFAULT_MAX_CONFIGS",
    "KERNELS",
    "Alignment",
    "BatchResult",
    "BinningPolicy",
    "Config",
    "ConfigSummary",
    "DecisionBatch",
    "Edge",
    "Evaluator",
    "FrameDetail",
    "Kernel",
    "KernelBank",
    "NoReturn",
    "Reduction",
    "Scan",
    "ScanBatch",
    "SectorGrid",
    "Settings",
    "SummaryAccumulator",
    "Unknown",
    "batch_scans",
    "check_grid_size",
    "clearance",
    "config_grid",
    "decide",
    "kernel_bank",
    "kernel_matrix",
    "parse_kernel",
    "register_kernel",
    "smooth",
]
