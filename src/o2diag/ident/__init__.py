"""Linear black-box identification (thesis §3.3, §4.4; DESIGN.md §2.4).

scikit-learn style estimators on plain arrays — u of shape (n_samples, n_inputs), y of shape
(n_samples,), or lists of such segments (MATLAB's ``merge(iddata)``: no lag crosses a segment
boundary): :class:`ARX`, :class:`ImpulseResponse`, :class:`N4SID`; structure search and delay
estimation; MATLAB's ``compare`` fit %.
"""

from o2diag.ident._data import fit_percent, rms_error
from o2diag.ident.arx import ARX
from o2diag.ident.impulse import ImpulseResponse
from o2diag.ident.structure import StructureSearch, arx_structure_search, estimate_delay
from o2diag.ident.subspace import N4SID

__all__ = ["ARX", "N4SID", "ImpulseResponse", "StructureSearch", "arx_structure_search",
           "estimate_delay", "fit_percent", "rms_error"]
