"""A chat-completions server on loopback for tests: speaks the OpenAI wire format, replies from a script."""

from __future__ import annotations

import contextlib
import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any, TypeVar

from funcanon.chat import ChatSettings

S = TypeVar("S", bound=ChatSettings)


class ChatServer:
    """Speaks POST /v1/chat/completions; replies from a script of (status, content) pairs, then the last one."""

    def __init__(self, script: list[tuple[int, str]], delay_s: float = 0.0) -> None:
        self.script = list(script)
        self.requests: list[dict[str, Any]] = []
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                outer.requests.append({"path": self.path, "body": body, "auth": self.headers.get("Authorization")})
                if delay_s:
                    threading.Event().wait(delay_s)
                status, content = outer.script.pop(0) if len(outer.script) > 1 else outer.script[0]
                payload = {"id": "c1", "object": "chat.completion", "model": body["model"],
                           "choices": [{"index": 0, "finish_reason": "stop",
                                        "message": {"role": "assistant", "content": content}}]}
                data = json.dumps(payload if status == 200 else {"error": "boom"}).encode()
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                with contextlib.suppress(BrokenPipeError):
                    self.wfile.write(data)

            def log_message(self, *args: object) -> None:
                pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()

    def settings(self, cls: type[S], **kw: Any) -> S:
        return cls(base_url=self.url, model="test-model", api_key="sk-test", backoff_s=0.01, **kw)

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
