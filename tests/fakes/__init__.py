"""Test fakes shared by the test packages (import as `tests.fakes.<module>`):

- mission: a mission built from plain arrays (config, scenario, SimVehicle), a fake TTA update, a
  planner that injects faults, and helpers to fly a runner and read its outputs;
- clock: a clock that moves only when a test moves it (timing tests without real sleeps).
"""
