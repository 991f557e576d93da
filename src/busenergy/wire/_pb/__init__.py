"""Generated protobuf bindings of proto/busenergy/v1 (scripts/gen_proto.sh)."""
