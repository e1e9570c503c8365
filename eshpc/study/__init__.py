"""The experiments: named flights, flight metrics, Table I, the Section VI experiments,
the robustness study and the benchmark. Nothing below this subpackage imports it."""
