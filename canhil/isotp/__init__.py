"""ISO 15765-2 (ISO-TP) transport on canhil's node API: frames, a link, an endpoint on a node."""

from canhil.isotp.endpoint import (
    DIAG_IDS,
    FUNCTIONAL_REQUEST_ID,
    PHYSICAL_REQUEST_ID,
    PHYSICAL_RESPONSE_ID,
    IsoTpEndpoint,
)
from canhil.isotp.link import IsoTpLink, IsoTpParams, LinkStats

__all__ = ["DIAG_IDS", "FUNCTIONAL_REQUEST_ID", "PHYSICAL_REQUEST_ID", "PHYSICAL_RESPONSE_ID",
           "IsoTpEndpoint", "IsoTpLink", "IsoTpParams", "LinkStats"]
