"""overseer's distributed services: one subpackage per service, all over one Zenoh bus.

`services.common` holds what they share: the wire protocol, key expressions, the Zenoh
session helper and the generic machine runtime.  Every service is a thin shell over it.
"""
