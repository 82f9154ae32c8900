"""The web package's errors."""

from robopocket_ros.domain.errors import RobopocketError


class WebError(RobopocketError):
    """The web phone: a packaged site that is missing or incomplete (a broken install)."""


class CertificateError(WebError):
    """A certificate that cannot be made as asked (bad host, files in the way)."""


class PairingError(WebError):
    """A bridge parameter file that does not say what pairing needs."""
