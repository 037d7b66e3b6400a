"""A local HTTP stand-in for the Hugging Face Hub endpoints that huggingface_hub calls to push and pull.

It speaks the wire protocol the real client expects (paths, JSON bodies, ndjson commits, the git-LFS
batch API with basic PUT transfers, `resolve` downloads with X-Repo-Commit / ETag / X-Linked-* headers,
X-Error-Code on failures), keeps repositories in memory as commits of whole file snapshots, and logs every
request so tests can check the sequence. It listens on 127.0.0.1 only, on a free port.

It hosts dataset and model repositories (`state.repos` and `state.models`, in separate namespaces as on the Hub).
What it does not model: xet storage (it reports xetEnabled false, so the client takes the LFS path),
multipart LFS uploads (files above 5 GB), pull requests, gated repos, rate limits, and the Hub's exact
rule for which files go to LFS (here: binary content, known binary suffixes, or ≥ 10 MB).
"""

from __future__ import annotations

import base64
import hashlib
import json
import re
import threading
import time
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import unquote, urlsplit

LFS_SUFFIXES = (".parquet", ".h5", ".hdf5", ".mcap", ".mp4", ".png", ".safetensors")
GITATTRIBUTES = b"*.parquet filter=lfs diff=lfs merge=lfs -text\n*.mp4 filter=lfs diff=lfs merge=lfs -text\n"


def git_blob_sha(data: bytes) -> str:
    return hashlib.sha1(b"blob %d\0" % len(data) + data).hexdigest()


@dataclass
class Commit:
    oid: str
    message: str
    files: dict[str, tuple[bytes, bool]]  # path -> (content, stored in LFS)


@dataclass
class Repo:
    repo_id: str
    private: bool
    commits: list[Commit] = field(default_factory=list)
    branches: dict[str, str] = field(default_factory=dict)
    tags: dict[str, str] = field(default_factory=dict)

    def resolve(self, revision: str) -> Commit | None:
        oid = self.branches.get(revision) or self.tags.get(revision) or revision
        return next((c for c in self.commits if c.oid == oid), None)


class HubState:
    def __init__(self) -> None:
        self.repos: dict[str, Repo] = {}  # dataset repositories
        self.models: dict[str, Repo] = {}  # model repositories (dcwm agents)
        self.lfs: dict[str, bytes] = {}  # sha256 -> content
        self.log: list[tuple[str, str]] = []  # (method, path) of every request, in order
        self.cards: list[dict] = []  # YAML front matter of every README.md validated
        self.lock = threading.Lock()
        self._counter = 0

    def new_oid(self, repo_id: str) -> str:
        self._counter += 1
        return hashlib.sha1(f"{repo_id}:{self._counter}:{time.time_ns()}".encode()).hexdigest()

    def calls(self) -> list[str]:
        return [f"{m} {p}" for m, p in self.log]


_REPO = r"/(?P<repo>[^/]+/[^/]+?)"
_API = r"^/api/(?P<kind>datasets|models)"
_FILES = r"^(?:/(?P<kind>datasets))?"  # a dataset's files are under /datasets/, a model's at the top
ROUTES = [
    ("POST", re.compile(r"^/api/repos/create$"), "create_repo"),
    ("POST", re.compile(r"^/api/validate-yaml$"), "validate_yaml"),
    ("GET", re.compile(rf"{_API}{_REPO}$"), "repo_info"),
    ("GET", re.compile(rf"{_API}{_REPO}/revision/(?P<rev>[^/]+)$"), "repo_info"),
    ("GET", re.compile(rf"{_API}{_REPO}/refs$"), "refs"),
    ("GET", re.compile(rf"{_API}{_REPO}/tree/(?P<rev>[^/]+)(?:/(?P<path>.*))?$"), "tree"),
    ("POST", re.compile(rf"{_API}{_REPO}/preupload/(?P<rev>[^/]+)$"), "preupload"),
    ("POST", re.compile(rf"{_API}{_REPO}/commit/(?P<rev>[^/]+)$"), "commit"),
    ("POST", re.compile(rf"{_API}{_REPO}/tag/(?P<rev>[^/]+)$"), "create_tag"),
    ("DELETE", re.compile(rf"{_API}{_REPO}/tag/(?P<tag>[^/]+)$"), "delete_tag"),
    ("POST", re.compile(rf"{_FILES}{_REPO}\.git/info/lfs/objects/batch$"), "lfs_batch"),
    ("PUT", re.compile(r"^/lfs-upload/(?P<oid>[0-9a-f]{64})$"), "lfs_put"),
    ("HEAD", re.compile(rf"{_FILES}{_REPO}/resolve/(?P<rev>[^/]+)/(?P<path>.+)$"), "resolve"),
    ("GET", re.compile(rf"{_FILES}{_REPO}/resolve/(?P<rev>[^/]+)/(?P<path>.+)$"), "resolve"),
]
# Calls that need a token. The LFS PUT does not: on the Hub its href is a pre-signed storage URL.
WRITES = {"create_repo", "preupload", "commit", "create_tag", "delete_tag", "lfs_batch"}


class _Handler(BaseHTTPRequestHandler):
    server: _Server
    timeout = 30  # a stalled client cannot hold a handler thread forever

    def log_message(self, *args) -> None:  # keep test output clean
        pass

    def do_GET(self) -> None:
        self._dispatch("GET")

    def do_HEAD(self) -> None:
        self._dispatch("HEAD")

    def do_POST(self) -> None:
        self._dispatch("POST")

    def do_PUT(self) -> None:
        self._dispatch("PUT")

    def do_DELETE(self) -> None:
        self._dispatch("DELETE")

    # -------------------------------------------------------------------------------------- plumbing
    def _dispatch(self, method: str) -> None:
        path = urlsplit(self.path).path
        state = self.server.state
        body = self.rfile.read(int(self.headers.get("Content-Length") or 0)) if method in ("POST", "PUT") else b""
        with state.lock:
            state.log.append((method, unquote(path)))
            for route_method, pattern, name in ROUTES:
                match = pattern.match(path)
                if route_method == method and match:
                    groups = match.groupdict()
                    models = "kind" in groups and groups.pop("kind") != "datasets"
                    args = {k: unquote(v) for k, v in groups.items() if v is not None}
                    if name in WRITES and not self.headers.get("Authorization", "").startswith("Bearer "):
                        return self._error(401, "Unauthorized", "Invalid username or password.")
                    repo = (state.models if models else state.repos).get(args.get("repo", ""))
                    if "repo" in args and name != "create_repo" and (repo is None or not self._may_read(repo)):
                        return self._error(404 if repo is None else 401, "RepoNotFound", "Repository not found")
                    return getattr(self, f"_{name}")(repo, body, **{k: v for k, v in args.items() if k != "repo"})
        self._error(404, None, f"no stand-in route for {method} {path}")

    def _may_read(self, repo: Repo) -> bool:
        return not repo.private or self.headers.get("Authorization", "").startswith("Bearer ")

    def _send(self, status: int, payload=None, headers: dict | None = None, raw: bytes | None = None) -> None:
        data = raw if raw is not None else (json.dumps(payload).encode() if payload is not None else b"")
        self.send_response(status)
        self.send_header("Content-Type", "application/json" if raw is None else "application/octet-stream")
        self.send_header("Content-Length", str(len(data)))
        for k, v in (headers or {}).items():
            self.send_header(k, v)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(data)

    def _error(self, status: int, code: str | None, message: str) -> None:
        headers = {"X-Error-Message": message, **({"X-Error-Code": code} if code else {})}
        self._send(status, {"error": message}, headers)

    def _commit_of(self, repo: Repo, rev: str) -> Commit | None:
        commit = repo.resolve(rev)
        if commit is None:
            self._error(404, "RevisionNotFound", f"Invalid rev id: {rev}")
        return commit

    # -------------------------------------------------------------------------------------- routes
    def _create_repo(self, _repo, body: bytes) -> None:
        request = json.loads(body or b"{}")
        kind = request.get("type") or "model"
        if kind not in ("dataset", "model"):
            return self._error(400, None, "the stand-in only hosts dataset and model repositories")
        repo_id = f"{request.get('organization') or 'user'}/{request['name']}"
        state = self.server.state
        repos = state.repos if kind == "dataset" else state.models
        url = f"{self.server.base_url}/{'datasets/' if kind == 'dataset' else ''}{repo_id}"
        if repo_id in repos:  # the Hub names the existing repo's url; huggingface_hub reads it
            return self._send(
                409,
                {"error": f"You already created this {kind} repo", "url": url},
                {"X-Error-Message": f"You already created this {kind} repo"},
            )
        repo = Repo(repo_id, bool(request.get("private")))
        initial = Commit(state.new_oid(repo_id), "initial commit", {".gitattributes": (GITATTRIBUTES, False)})
        repo.commits.append(initial)
        repo.branches["main"] = initial.oid
        repos[repo_id] = repo
        self._send(200, {"url": url, "name": repo_id})

    def _validate_yaml(self, _repo, body: bytes) -> None:
        """README.md front matter must be a YAML mapping (the Hub also checks its keys against a schema)."""
        import yaml

        content = json.loads(body)["content"]
        match = re.match(r"^---\n(.*?)\n---\n", content, re.S)
        if not match:
            return self._send(200, {"errors": [], "warnings": [{"message": "empty or missing yaml metadata"}]})
        try:
            meta = yaml.safe_load(match.group(1))
        except yaml.YAMLError as exc:
            return self._send(400, {"errors": [{"message": f"invalid YAML: {exc}"}], "warnings": []})
        if not isinstance(meta, dict) or not isinstance(meta.get("license", ""), str):
            return self._send(400, {"errors": [{"message": "metadata must be a mapping with a string license"}]})
        self.server.state.cards.append(meta)
        self._send(200, {"errors": [], "warnings": []})

    def _repo_info(self, repo: Repo, _body, rev: str = "main") -> None:
        commit = self._commit_of(repo, rev)
        if commit:
            self._send(
                200,
                {
                    "id": repo.repo_id,
                    "sha": commit.oid,
                    "private": repo.private,
                    "xetEnabled": False,
                    "siblings": [{"rfilename": p} for p in sorted(commit.files)],
                    "tags": [],
                },
            )

    def _refs(self, repo: Repo, _body) -> None:
        def ref(kind: str, name: str, oid: str) -> dict:
            return {"name": name, "ref": f"refs/{kind}/{name}", "targetCommit": oid}

        self._send(
            200,
            {
                "branches": [ref("heads", n, o) for n, o in repo.branches.items()],
                "tags": [ref("tags", n, o) for n, o in repo.tags.items()],
                "converts": [],
            },
        )

    def _tree(self, repo: Repo, _body, rev: str, path: str = "") -> None:
        commit = self._commit_of(repo, rev)
        if commit:
            entries = []
            for p, (data, lfs) in sorted(commit.files.items()):
                if not path or p.startswith(path.rstrip("/") + "/"):
                    entry = {"type": "file", "path": p, "size": len(data), "oid": git_blob_sha(data)}
                    if lfs:
                        entry["lfs"] = {"oid": hashlib.sha256(data).hexdigest(), "size": len(data), "pointerSize": 134}
                    entries.append(entry)
            self._send(200, entries)

    def _preupload(self, repo: Repo, body: bytes, rev: str) -> None:
        if self._commit_of(repo, rev) is None:
            return
        files = []
        for f in json.loads(body)["files"]:
            sample = base64.b64decode(f.get("sample", ""))
            lfs = f["size"] >= 10 * 1024 * 1024 or b"\0" in sample or f["path"].endswith(LFS_SUFFIXES)
            files.append(
                {"path": f["path"], "uploadMode": "lfs" if lfs else "regular", "shouldIgnore": False, "oid": None}
            )
        self._send(200, {"files": files, "commitOid": repo.branches.get(rev, rev)})

    def _lfs_batch(self, _repo: Repo, body: bytes) -> None:
        request = json.loads(body)
        objects = []
        for obj in request["objects"]:
            entry = {"oid": obj["oid"], "size": obj["size"]}
            if obj["oid"] not in self.server.state.lfs:  # already stored: no actions, the client skips the upload
                entry["actions"] = {"upload": {"href": f"{self.server.base_url}/lfs-upload/{obj['oid']}", "header": {}}}
            objects.append(entry)
        self._send(200, {"transfer": "basic", "objects": objects})

    def _lfs_put(self, _repo, body: bytes, oid: str) -> None:
        if hashlib.sha256(body).hexdigest() != oid:
            return self._error(400, None, "sha256 mismatch")
        self.server.state.lfs[oid] = body
        self._send(200, {})

    def _commit(self, repo: Repo, body: bytes, rev: str) -> None:
        parent = self._commit_of(repo, rev)
        if parent is None:
            return
        files = dict(parent.files)
        message = ""
        for line in body.decode().splitlines():
            item = json.loads(line)
            key, value = item["key"], item["value"]
            if key == "header":
                message = value["summary"]
            elif key == "file":
                files[value["path"]] = (base64.b64decode(value["content"]), False)
            elif key == "lfsFile":
                content = self.server.state.lfs.get(value["oid"])
                if content is None:
                    return self._error(422, None, f"LFS object {value['oid']} of {value['path']} was never uploaded")
                files[value["path"]] = (content, True)
            elif key == "deletedFile":
                files.pop(value["path"], None)
            elif key == "deletedFolder":
                files = {p: v for p, v in files.items() if not p.startswith(value["path"].rstrip("/") + "/")}
        commit = Commit(self.server.state.new_oid(repo.repo_id), message, files)
        repo.commits.append(commit)
        repo.branches[rev if rev in repo.branches else "main"] = commit.oid
        self._send(
            200,
            {
                "commitUrl": f"{self.server.base_url}/datasets/{repo.repo_id}/commit/{commit.oid}",
                "commitOid": commit.oid,
                "pullRequestUrl": None,
            },
        )

    def _create_tag(self, repo: Repo, body: bytes, rev: str) -> None:
        commit = self._commit_of(repo, rev)
        if commit is None:
            return
        tag = json.loads(body)["tag"]
        if tag in repo.tags:
            return self._error(409, None, f"Tag {tag} already exists")
        repo.tags[tag] = commit.oid
        self._send(200, {})

    def _delete_tag(self, repo: Repo, _body, tag: str) -> None:
        if repo.tags.pop(tag, None) is None:
            return self._error(404, "RevisionNotFound", f"Tag {tag} not found")
        self._send(200, {})

    def _resolve(self, repo: Repo, _body, rev: str, path: str) -> None:
        commit = self._commit_of(repo, rev)
        if commit is None:
            return
        if path not in commit.files:
            return self._error(404, "EntryNotFound", f"{path} does not exist at {rev}")
        data, lfs = commit.files[path]
        headers = {"X-Repo-Commit": commit.oid, "ETag": f'"{git_blob_sha(data)}"'}
        if lfs:
            headers.update({"X-Linked-Etag": f'"{hashlib.sha256(data).hexdigest()}"', "X-Linked-Size": str(len(data))})
        self._send(200, headers=headers, raw=data)


class _Server(ThreadingHTTPServer):
    daemon_threads = True

    def __init__(self) -> None:
        super().__init__(("127.0.0.1", 0), _Handler)  # loopback only, any free port
        self.state = HubState()
        self.base_url = f"http://127.0.0.1:{self.server_address[1]}"


class HubStandIn:
    """Start with `with HubStandIn() as hub:`; `hub.url` is the endpoint, `hub.state` the repositories and log.

    Keep one per test session: huggingface_hub reads HF_ENDPOINT once, at import, for some URL parsing.
    """

    def __enter__(self) -> HubStandIn:
        self._server = _Server()
        self.url = self._server.base_url
        self.state = self._server.state
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
        self._thread.start()
        return self

    def reset(self) -> None:
        """Forget every repository and request (a fresh Hub at the same address)."""
        self._server.state = self.state = HubState()

    def __exit__(self, *exc) -> None:
        self._server.shutdown()
        self._server.server_close()
        self._thread.join(timeout=5)
