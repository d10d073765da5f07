"""File formats the operator writes: the plan JSON and ground-control mission/zone exports."""
