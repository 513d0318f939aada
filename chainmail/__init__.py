"""ChainMail soft-tissue deformation: exact multi-sponsor projection, a faithful baseline, safe relaxation.

Knows nothing of anatomy or of any viewer: bodies are elements joined by links, moved by sponsors.
"""

from .body import METHODS as METHODS
from .body import Body as Body
from .body import BodyState as BodyState
from .body import DeformResult as DeformResult
from .body import RelaxResult as RelaxResult
from .material import RIGID as RIGID
from .material import Material as Material

__all__ = ["METHODS", "RIGID", "Body", "BodyState", "DeformResult", "Material", "RelaxResult"]
