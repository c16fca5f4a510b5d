"""The runtime: scenarios, the loop that owns time, the plants, and the
vocabulary of what a run holds.

    scenario.py   scenarios: TOML -> frozen, validated objects; ``--set`` overrides
    loop.py       Simulation: build a run, step it, run it with consumers
    records.py    StepRecord (one tick), RunHeader (what produced a run), RunEnd, Consumer
    fields.py     FIELDS, the one table of per-tick quantities; TickBatch, Tick
    batching.py   records -> TickBatches, once a run for every TickConsumer
    summary.py    summary.json from the team metrics
    results.py    RunData (a run's arrays), TickCollector, run()
    provenance.py versions recorded in every output
    plants/       the kinematic (exact Eq. 10) and MuJoCo plants, and the MJCF scene
"""

from .._lazy import lazy_attributes

__all__ = [
    "Scenario",
    "ScenarioError",
    "load_scenario",
    "parse_scenario",
    "Simulation",
    "StepRecord",
    "RunHeader",
    "RunEnd",
    "Consumer",
    "FIELDS",
    "TickBatch",
    "Tick",
    "TickConsumer",
    "RunData",
    "TickCollector",
    "run",
    "versions",
]

__getattr__, __dir__ = lazy_attributes(
    __name__,
    {
        "Scenario": ".scenario",
        "ScenarioError": ".scenario",
        "load_scenario": ".scenario",
        "parse_scenario": ".scenario",
        "Simulation": ".loop",
        "StepRecord": ".records",
        "RunHeader": ".records",
        "RunEnd": ".records",
        "Consumer": ".records",
        "FIELDS": ".fields",
        "TickBatch": ".fields",
        "Tick": ".fields",
        "TickConsumer": ".batching",
        "RunData": ".results",
        "TickCollector": ".results",
        "run": ".results",
        "versions": ".provenance",
    },
)
