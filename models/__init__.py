"""Symbolic plant models (CasADi) of the scenarios; exported as FMUs into ``fmus/``."""
