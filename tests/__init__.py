"""capd's test suite (a package so tests can share helpers such as tests.osc_receiver)."""
