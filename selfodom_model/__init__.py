"""selfodom_model: the SelfOdom networks, losses and two-stage trainer; reads shards only."""

__version__ = "0.1.0"
