"""TensorDict stages of the detector graph. Each declares the keys it reads and writes.

The plain layers they wrap live in `eon.nn`; these wrappers are the only code that knows keys.
"""

from eon.modules.aggregation import VoteAggregation, region_orientation_mode
from eon.modules.postprocess import PostProcess
from eon.modules.proposal import Proposal, ProposalHead
from eon.modules.resumption import Resumption
from eon.modules.seeds import SeedExtraction
from eon.modules.suspension import InvariantPooling, OrientationHeads, Suspension, suspend
from eon.modules.voting import VoteGenerator, Voting

__all__ = [
    "SeedExtraction",
    "OrientationHeads",
    "Suspension",
    "InvariantPooling",
    "suspend",
    "VoteGenerator",
    "Voting",
    "VoteAggregation",
    "region_orientation_mode",
    "ProposalHead",
    "Proposal",
    "Resumption",
    "PostProcess",
]
