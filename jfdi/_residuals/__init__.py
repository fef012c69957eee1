"""The residual stage: residual families behind one protocol (see ``protocol``), the shared
quadrature accumulator, the energy residual R_d and the state (isolation) residuals."""
