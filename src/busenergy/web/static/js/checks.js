// The system checks (SYSTEM.md 9): names, bits and meanings come from /api/checks.
import { getJSON } from "./api.js";

let cached = null;
export async function loadChecks() {
  if (!cached) cached = getJSON("/api/checks");
  return cached;
}

// Checks whose bit is clear in `mask` (none when there is no prediction).
export function failed(checks, mask) {
  if (typeof mask !== "number") return [];
  return checks.filter((c) => !(mask & c.bit));
}
