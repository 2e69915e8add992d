// Turning API failures into sentences a user understands.

export class ApiError extends Error {
  status: number;
  detail: unknown;
  constructor(status: number, message: string, detail?: unknown) {
    super(message);
    this.name = "ApiError";
    this.status = status;
    this.detail = detail;
  }
}

function locToText(loc: unknown): string {
  if (!Array.isArray(loc)) return "";
  const parts = loc.filter((p) => p !== "body" && p !== "query" && p !== "path");
  return parts.join(".");
}

/** Extract a readable message from a FastAPI-style error body (string detail or a list of issues). */
export function messageFromBody(status: number, body: unknown): string {
  const detail = body && typeof body === "object" ? (body as Record<string, unknown>).detail ?? body : body;
  if (typeof detail === "string" && detail.trim()) return detail;
  if (Array.isArray(detail)) {
    const msgs = detail.map((d) => {
      if (d && typeof d === "object") {
        const o = d as Record<string, unknown>;
        const where = locToText(o.loc);
        const msg = String(o.msg ?? o.message ?? JSON.stringify(o));
        return where ? `${where}: ${msg}` : msg;
      }
      return String(d);
    });
    if (msgs.length) return msgs.join("; ");
  }
  if (detail && typeof detail === "object") {
    const o = detail as Record<string, unknown>;
    if (typeof o.message === "string") return o.message;
    if (typeof o.error === "string") return o.error;
  }
  return statusText(status);
}

export function statusText(status: number): string {
  switch (status) {
    case 0:
      return "The server could not be reached. Check that the backend is running, then try again.";
    case 400:
    case 422:
      return "The server did not accept this input.";
    case 401:
    case 403:
      return "You are not allowed to do this (sign in again or check your token).";
    case 404:
      return "This item no longer exists (or belongs to someone else).";
    case 409:
      return "This can't be done right now: the iteration is no longer waiting for feedback.";
    case 413:
      return "The request is too large.";
    default:
      return status >= 500
        ? "The server hit an internal error. Your input is kept; try again in a moment."
        : `The request failed (HTTP ${status}).`;
  }
}

export function errorText(e: unknown): string {
  if (e instanceof ApiError) return e.message;
  if (e instanceof TypeError) return statusText(0);
  if (e instanceof Error) return e.message;
  return String(e);
}
