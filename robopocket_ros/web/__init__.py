"""The web phone: the static page the bridge serves at ``GET /`` (docs/web-phone.md)."""

from robopocket_ros.web.errors import WebError
from robopocket_ros.web.site import PAGE_PATHS, StaticFile, WebSite, phone_url

__all__ = ['PAGE_PATHS', 'StaticFile', 'WebError', 'WebSite', 'phone_url']
