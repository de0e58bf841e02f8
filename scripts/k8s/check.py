#!/usr/bin/env python3
"""Checks the Kubernetes manifests of scripts/k8s (run by scripts/test.sh; needs PyYAML).

Beyond parsing as YAML: every document has apiVersion, kind and metadata.name; every Job's pods
use restartPolicy Never or OnFailure, name an image and a command, and mount only volumes they
declare, whose claims are the PersistentVolumeClaims of pvc.yaml; every path a command names
lies under one of its mounts; an Indexed Job runs `--shard auto` with `--shard-count` equal to
its completions; every other Job is a single completion. Exits 1 with the file and the reason.
"""
import pathlib
import sys

import yaml

HERE = pathlib.Path(__file__).resolve().parent


def fail(path, msg):
    print(f"{path.name}: {msg}", file=sys.stderr)
    sys.exit(1)


def main():
    docs = []
    for path in sorted(HERE.glob("*.yaml")):
        with open(path, encoding="utf-8") as f:
            try:
                for doc in yaml.safe_load_all(f):
                    if doc is not None:
                        docs.append((path, doc))
            except yaml.YAMLError as e:
                fail(path, f"not YAML: {e}")
    if not docs:
        fail(HERE, "no manifests")
    claims = set()
    for path, doc in docs:
        for key in ("apiVersion", "kind"):
            if not isinstance(doc.get(key), str):
                fail(path, f"no {key}")
        if not (doc.get("metadata") or {}).get("name"):
            fail(path, "no metadata.name")
        if doc["kind"] == "PersistentVolumeClaim":
            if "ReadWriteMany" not in doc["spec"].get("accessModes", []):
                fail(path, "the shared volume must be ReadWriteMany")
            claims.add(doc["metadata"]["name"])
    jobs = 0
    for path, doc in docs:
        if doc["kind"] != "Job":
            continue
        jobs += 1
        if doc["apiVersion"] != "batch/v1":
            fail(path, f"a Job of apiVersion {doc['apiVersion']}")
        spec = doc["spec"]
        pod = spec["template"]["spec"]
        if pod.get("restartPolicy") not in ("Never", "OnFailure"):
            fail(path, "a Job's pods need restartPolicy Never or OnFailure")
        volumes = {}
        for v in pod.get("volumes", []):
            claim = (v.get("persistentVolumeClaim") or {}).get("claimName")
            if claim not in claims:
                fail(path, f"volume {v.get('name')} claims {claim!r}, not one of {sorted(claims)}")
            volumes[v["name"]] = claim
        for c in pod["containers"]:
            if not c.get("image"):
                fail(path, f"container {c.get('name')} has no image")
            cmd = c.get("command")
            if not (isinstance(cmd, list) and cmd and all(isinstance(a, str) for a in cmd)):
                fail(path, f"container {c.get('name')}: the command must be a list of strings")
            mounts = []
            for m in c.get("volumeMounts", []):
                if m["name"] not in volumes:
                    fail(path, f"mount of the undeclared volume {m['name']}")
                mounts.append(m["mountPath"].rstrip("/") + "/")
            for a in cmd:
                if a.startswith("/") and not any(a.startswith(m) for m in mounts):
                    fail(path, f"{a} is on none of the mounts {mounts}")
            if spec.get("completionMode") == "Indexed":
                n = spec.get("completions")
                if not (isinstance(n, int) and n >= 1):
                    fail(path, "an Indexed Job needs completions >= 1")
                if not (1 <= spec.get("parallelism", n) <= n):
                    fail(path, "parallelism must be between 1 and completions")
                flags = dict(zip(cmd, cmd[1:]))
                if flags.get("--shard") != "auto":
                    fail(path, "an Indexed Job's pods run --shard auto")
                if flags.get("--shard-count") != str(n):
                    fail(path, f"--shard-count {flags.get('--shard-count')} is not completions {n}")
            elif spec.get("completions", 1) != 1:
                fail(path, "a non-indexed Job here is one step: completions 1")
    if jobs == 0:
        fail(HERE, "no Job")
    print(f"k8s manifests: {len(docs)} documents ({jobs} Jobs) check out")


if __name__ == "__main__":
    main()
