// Test helpers: a stubbed global fetch that routes by path, and a server-sent event stream to feed.
import { vi } from "vitest";

export interface SeenRequest {
  method: string;
  url: URL;
  headers: Headers;
  signal: AbortSignal | null | undefined;
}

type Route = (req: SeenRequest) => Response | Promise<Response> | undefined;

/** Replace globalThis.fetch; each request is recorded and answered by the first route that answers. */
export function stubFetch(...routes: Route[]) {
  const requests: SeenRequest[] = [];
  const fetchMock = vi.fn(async (input: RequestInfo | URL, init?: RequestInit) => {
    const req = input instanceof Request ? input : null;
    const seen: SeenRequest = {
      method: (init?.method ?? req?.method ?? "GET").toUpperCase(),
      url: new URL(req ? req.url : String(input), "http://localhost"),
      headers: new Headers(init?.headers ?? req?.headers),
      signal: init?.signal ?? req?.signal,
    };
    requests.push(seen);
    for (const r of routes) {
      const res = await r(seen);
      if (res) return res;
    }
    return json({ detail: `no route for ${seen.method} ${seen.url.pathname}` }, 404);
  });
  vi.stubGlobal("fetch", fetchMock);
  return { fetchMock, requests };
}

export function json(body: unknown, status = 200, headers: Record<string, string> = {}): Response {
  return new Response(JSON.stringify(body), { status, headers: { "Content-Type": "application/json", ...headers } });
}

/** A text/event-stream response whose events the test sends one by one (framed like sse-starlette: CRLF). */
export function sseStream() {
  const enc = new TextEncoder();
  let ctrl!: ReadableStreamDefaultController<Uint8Array>;
  const body = new ReadableStream<Uint8Array>({
    start(c) {
      ctrl = c;
    },
  });
  const response = new Response(body, { status: 200, headers: { "Content-Type": "text/event-stream; charset=utf-8" } });
  return {
    response,
    send(event: string, data: unknown) {
      ctrl.enqueue(enc.encode(`event: ${event}\r\ndata: ${JSON.stringify(data)}\r\n\r\n`));
    },
    raw(text: string) {
      ctrl.enqueue(enc.encode(text));
    },
    end() {
      ctrl.close();
    },
  };
}
