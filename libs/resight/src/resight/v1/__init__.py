"""Generated protobuf messages of the resight.v1 schema package (make proto regenerates them)."""
