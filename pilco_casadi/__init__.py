"""pilco-casadi: PILCO policy search with Gaussian-process models and exact moment matching in CasADi.

Layers (see the README):

- :mod:`pilco_casadi.gp` -- SE-ARD Gaussian-process dynamics model, trained by evidence maximisation;
- :mod:`pilco_casadi.moments` -- moments of GP predictions and trigonometric / squashing maps of Gaussian inputs;
- :mod:`pilco_casadi.policy`, :mod:`pilco_casadi.cost` -- RBF and linear policies, saturating and quadratic costs;
- :mod:`pilco_casadi.plant` -- FMU plants simulated with fmpy under zero-order hold.
"""

__version__ = "0.1.0.dev0"
