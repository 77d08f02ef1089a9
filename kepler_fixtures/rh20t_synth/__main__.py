"""`python -m kepler_fixtures.rh20t_synth --out DIR --seed 0`: the same command as `kepler-synth-rh20t`."""

from kepler_fixtures.rh20t_synth import main

if __name__ == "__main__":
    raise SystemExit(main())
