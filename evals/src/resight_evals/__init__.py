"""resight's evaluations and benchmarks that span services (reached through ``resight eval`` / ``resight bench``)."""
