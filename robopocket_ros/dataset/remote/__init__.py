"""Episodes between hosts: manifests of their files, serving them over HTTP, mirroring
another host's root."""
