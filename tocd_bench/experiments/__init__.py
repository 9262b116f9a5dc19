"""The paper's experiments: the evaluation protocol (sections of the test routes) and,
built on it, the presets and the reproduction."""
