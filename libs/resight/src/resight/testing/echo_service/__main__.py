"""``python -m resight.testing.echo_service`` (settings: RESIGHT_ECHO_*, RESIGHT_BUS_*)."""

from resight.runtime import run_service
from resight.testing.echo_service import EchoService, EchoSettings


def main() -> None:
    settings = EchoSettings()
    run_service(settings.service_name(), lambda node: EchoService(node, settings))


if __name__ == "__main__":
    main()
