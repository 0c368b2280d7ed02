"""The run: `sesa train` composes the services (replay, learner, depth, actors, evaluator) into one
training run, on one machine or a Ray cluster (launcher.py), and hosts them as Ray actors
(ray_actors.py).

It sits above the services and imports them; it never imports the benches (services/bench/), the
study or the CLI, and no service imports it (tests/test_layering.py holds both to that).
"""
