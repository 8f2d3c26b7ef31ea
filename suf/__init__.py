"""Smallest Unrejectable Force (SUF) and the Rejectable Force Polytope (RFP)."""
