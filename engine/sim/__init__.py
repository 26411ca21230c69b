"""Simulation: nights, observations, RV extraction, budgets, result cache."""
