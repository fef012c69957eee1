"""The identification stage: after isolation, each candidate parameter's faulty value and
onset fitted to the measurements through the differentiable fixed-step plant (Levenberg–
Marquardt on the value and the window's initial state, the onset profiled on the samples)."""
