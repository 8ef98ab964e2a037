"""Throughput of the engine, the trainer and the evaluator: what `ahtbench bench` measures
(`throughput`); the command itself, which parses and prints, is `ahtbench.commands.bench`."""
