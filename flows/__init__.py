"""Prefect flows that only wire tasks: synthesize, train, denoise, sections, inspect, evaluate, compare."""
