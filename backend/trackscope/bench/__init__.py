"""Benchmarks: the chapter-3 seed study (:mod:`trackscope.bench.seed`) and the speed benchmark
(:mod:`trackscope.bench.speed`).  Commands, not tests: ``trackscope bench seed|speed``."""
