"""The replay stage: recorded measurements (CSV, Parquet or a DataFrame) read and checked, the
recorded inputs as source signals, the measurement-noise estimate, and the residual families
run over the recorded samples instead of a simulated plant. It sits above ``_simulate``
(whose pipeline parts it reuses) and below ``_study``, ``_report`` and the command line."""
