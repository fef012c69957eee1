"""The plant stage: integrators as objects (fixed-step RK4 with exact event splits, diffrax
adaptive) behind one small interface, and the measurement step."""
