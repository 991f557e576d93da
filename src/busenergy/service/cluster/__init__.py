"""Several ``busenergy serve --group`` workers sharing one fleet over NATS JetStream.

- :mod:`~busenergy.service.cluster.settings`: the group's settings and the names it uses
  (stream, partition subjects, consumers, key-value buckets), the NATS server's mapping;
- :mod:`~busenergy.service.cluster.worker`: leases, partitions, checkpoint-then-ack,
  takeover, store failures, drain;
- :mod:`~busenergy.service.cluster.checkpoint`: a vehicle's checkpoint (engine snapshot,
  ingest order, stream sequence covered);
- :mod:`~busenergy.service.cluster.service`: the worker's fleet service and the group's
  view of every vehicle;
- :mod:`~busenergy.service.cluster.uplink`: ``jetstream://``, telemetry into the stream.
"""

from busenergy.service.cluster.settings import ClusterSettings, server_mapping

__all__ = ["ClusterSettings", "server_mapping"]
