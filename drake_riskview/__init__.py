"""drake_riskview: risk-averse navigation with active perception on Drake.

Functional core (plain numpy/torch modules, no Drake imports): ``avar``, ``risk_field``,
``observed``, ``planning``, ``splats``, ``render``, ``mapping``, ``fisher``, ``eig``, ``nbv``.
Drake shell: ``scenes``, ``robot``, ``systems``, ``viz``.
"""

__version__ = "0.1.0"
