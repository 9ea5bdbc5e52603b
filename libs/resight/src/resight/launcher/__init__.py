"""The launcher: the host's Zenoh router and every service of a profile, each as its own supervised
process (the router first; the launcher itself joins it as a client).

Commands: ``resight up`` (:mod:`resight.launcher.cli_up`), ``resight down``
(:mod:`resight.launcher.cli_down`), ``resight status`` (:mod:`resight.launcher.cli_status`).

Python API (tests inject small real services this way)::

    from resight.launcher.profiles import ServiceSpec
    from resight.launcher.supervisor import Launcher
    launcher = Launcher([ServiceSpec("echo", "resight.testing.echo_service")],
                        BusSettings(mode="router", listen=["tcp/127.0.0.1:7447"], connect=[]),
                        run_dir=..., data_dir=...)
    launcher.start(); ...; launcher.stop()          # or launcher.wait(stop_event)

and :func:`resight.launcher.status.collect(node, wait_s)` for what ``resight status`` reports.
"""
