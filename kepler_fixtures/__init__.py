"""Fixtures for the tests, the demo and the benches: generators of synthetic data in real layouts.

Not product code: no module of lerobot_kepler, converters or the plugins imports this package (the
layers contract in pyproject.toml keeps it on top). `rh20t_synth` writes RH20T scenes in the official
on-disk layout with the real data's traps, for the converter and everything downstream of it.
"""
