"""The write half of the locally served hub: olah mirrors repositories read-only, so uploads
(`HfApi.create_repo`, `upload_folder`, hence `push_to_hub`) go to this HTTP server in front of it.

It answers the hub endpoints an upload uses, with the hub's request and response formats
(huggingface_hub/_commit_api.py, hf_api.py):
- POST /api/repos/create                      -> a git repo at <mirrors>/models/<org>/<name>
- POST /api/validate-yaml                     -> the README's metadata checked by card_rules.card_errors
- POST /api/models/<org>/<name>/preupload/<rev>  -> every file "regular" (inline base64, no LFS)
- POST /api/models/<org>/<name>/commit/<rev>     -> the ndjson commit as a git commit on branch <rev>
and forwards every other request to olah, which then serves what was committed. Nothing leaves 127.0.0.1.
"""

from __future__ import annotations

import base64
import http.client
import json
import re
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import urlsplit

from .card_rules import card_errors

REPO_PATH = re.compile(r"^/api/models/(?P<org>[^/]+)/(?P<name>[^/]+)/(?P<action>preupload|commit)/(?P<rev>[^/?]+)")
HOP_HEADERS = {"connection", "keep-alive", "transfer-encoding", "host", "content-length"}


class WritableHub:
    """A server on 127.0.0.1 in front of olah at `upstream`, committing uploads into `mirrors` with `git`."""

    def __init__(self, upstream: str, mirrors: Path, git):
        self.upstream, self.mirrors, self.git = urlsplit(upstream), mirrors, git
        self.lock = threading.Lock()  # one commit at a time per server: git's index is not shared-safe
        self.server = ThreadingHTTPServer(("127.0.0.1", 0), self._handler())
        self.endpoint = f"http://127.0.0.1:{self.server.server_address[1]}"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    def __enter__(self) -> WritableHub:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.server.shutdown()
        self.server.server_close()
        self.thread.join()

    def repo(self, org: str, name: str) -> Path:
        return self.mirrors / "models" / org / name

    # ---- the hub's write endpoints ------------------------------------------------------------------
    def create_repo(self, body: dict) -> tuple[int, dict]:
        if body.get("type", "model") != "model" or not body.get("organization"):
            return 400, {"error": "this test hub holds model repos named <org>/<name> only"}
        repo = self.repo(body["organization"], body["name"])
        url = {"url": f"{self.endpoint}/{body['organization']}/{body['name']}"}
        if repo.exists():
            return 409, {"error": "You already created this model repo", **url}
        repo.mkdir(parents=True)
        self.git(repo, "init", "-q", "-b", "main")
        self.git(repo, "commit", "-q", "--allow-empty", "-m", "initial commit")  # the hub's new repos have one
        return 200, url

    def validate_yaml(self, body: dict) -> tuple[int, dict]:
        errors = card_errors(body.get("content", ""))
        return (400 if errors else 200), {"errors": [{"message": e} for e in errors], "warnings": []}

    def preupload(self, org: str, name: str, body: dict) -> tuple[int, dict]:
        if not self.repo(org, name).exists():
            return 404, {"error": "Repository not found"}
        return 200, {"files": [{"path": f["path"], "uploadMode": "regular", "shouldIgnore": False} for f in body["files"]]}

    def commit(self, org: str, name: str, revision: str, lines: list[dict]) -> tuple[int, dict]:
        repo = self.repo(org, name)
        if not repo.exists():
            return 404, {"error": "Repository not found"}
        if revision != "main":
            return 400, {"error": "this test hub commits to branch main only"}
        header = next((line["value"] for line in lines if line["key"] == "header"), None)
        if header is None:
            return 400, {"error": "commit without a header line"}
        with self.lock:
            for line in lines:
                value = line["value"]
                if line["key"] == "file" and value.get("encoding") == "base64":
                    target = repo / value["path"]
                    target.parent.mkdir(parents=True, exist_ok=True)
                    target.write_bytes(base64.b64decode(value["content"]))
                elif line["key"] == "deletedFile":
                    (repo / value["path"]).unlink()
                elif line["key"] != "header":
                    return 400, {"error": f"this test hub does not take {line['key']} operations"}
            self.git(repo, "add", "-A")
            message = header["summary"] + (f"\n\n{header['description']}" if header.get("description") else "")
            self.git(repo, "commit", "-q", "-m", message)
            oid = self.git(repo, "rev-parse", "HEAD")
        return 200, {"commitUrl": f"{self.endpoint}/{org}/{name}/commit/{oid}", "commitOid": oid, "pullRequestUrl": None}

    def _handler(self):
        hub = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):  # quiet: pytest shows failures, not access logs
                pass

            def _body(self) -> bytes:
                return self.rfile.read(int(self.headers.get("Content-Length") or 0))

            def _reply(self, status: int, payload: dict) -> None:
                data = json.dumps(payload).encode()
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def do_POST(self):
                path = urlsplit(self.path).path
                if path == "/api/repos/create":
                    return self._reply(*hub.create_repo(json.loads(self._body())))
                if path == "/api/validate-yaml":
                    return self._reply(*hub.validate_yaml(json.loads(self._body())))
                if match := REPO_PATH.match(path):
                    body = self._body()
                    if match["action"] == "preupload":
                        return self._reply(*hub.preupload(match["org"], match["name"], json.loads(body)))
                    lines = [json.loads(line) for line in body.splitlines() if line.strip()]
                    return self._reply(*hub.commit(match["org"], match["name"], match["rev"], lines))
                self._forward(self._body())

            def do_GET(self):
                self._forward(None)

            def do_HEAD(self):
                self._forward(None)

            def _forward(self, body: bytes | None) -> None:
                """The request as it came, to olah; olah's answer as it came (redirects are not followed)."""
                connection = http.client.HTTPConnection(hub.upstream.hostname, hub.upstream.port, timeout=60)
                headers = {k: v for k, v in self.headers.items() if k.lower() not in HOP_HEADERS}
                connection.request(self.command, self.path, body=body, headers=headers)
                response = connection.getresponse()
                data = response.read()
                self.send_response(response.status)
                for key, value in response.getheaders():
                    if key.lower() not in HOP_HEADERS:
                        self.send_header(key, value)
                self.send_header("Content-Length", str(len(data)) if self.command != "HEAD" else response.getheader("Content-Length", "0"))
                self.end_headers()
                if self.command != "HEAD":
                    self.wfile.write(data)
                connection.close()

        return Handler
