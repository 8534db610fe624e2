"""deploy/k8s: the kustomize base, the GPU overlay and the models component render, validate and
agree with the image and the service's settings. No cluster and no kustomize binary needed.

`render` applies the subset of kustomize these manifests use (resources, components,
strategic-merge patches given by path, images) and refuses anything else, so a manifest edit
that relies on more fails here instead of rendering wrongly. Every rendered object is validated
by kubernetes-validate against the strict schemas (unknown fields fail) of the pinned oldest and
newest Kubernetes versions supported. Where `kubectl` is installed, its built-in kustomize
renders the same variants and must give the same objects as `render`.
"""

import copy
import os
import re
import shutil
import subprocess
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import kubernetes_validate
import pytest
import yaml

from service.settings import Settings

REPO = Path(__file__).resolve().parents[3]
K8S = REPO / "deploy" / "k8s"
MODELS = K8S / "components" / "models"
DOCKERFILE = (REPO / "docker" / "Dockerfile").read_text()

# Oldest and newest Kubernetes minor versions the manifests are checked against; both must be
# schemas kubernetes-validate ships (1.37.0 ships 1.x schemas up to 1.37).
KUBERNETES_VERSIONS = ("1.30", "1.37")

# Variant ids avoid the word "gpu": tests/conftest.py skips tests with a "gpu" keyword without CUDA.
VARIANTS: dict[str, tuple[Path, tuple[Path, ...]]] = {
    "cpu": (K8S / "base", ()),
    "cuda": (K8S / "gpu", ()),
    "cpu+models": (K8S / "base", (MODELS,)),
    "cuda+models": (K8S / "gpu", (MODELS,)),
}
COMMON_LABELS = {
    "app.kubernetes.io/name": "uhmr-service",
    "app.kubernetes.io/instance": "uhmr-service",
    "app.kubernetes.io/part-of": "u-hmr",
    "app.kubernetes.io/managed-by": "kustomize",
}
CONTAINER = "uhmr"

# docs/service.md "Memory": resident memory after warm-up and 1,000 mixed requests
# (bench/results/memory.md) and the highest peak under bursts (bench/results/overload.md).
WARM_RSS_MIB = 601
BURST_PEAK_RSS_MIB = 1021
NETWORK_INPUT_PX = 256  # S: one crop is 3 x S x S float32 per view in flight

# --------------------------------------------------------------------------------------------
# Rendering: the kustomize subset


class RenderError(Exception):
    """The kustomization asks for something `render` does not implement, or is inconsistent."""


KUSTOMIZATION_KEYS = {"apiVersion", "kind", "resources", "components", "patches", "images"}
# patchMergeKey of the PodSpec lists the patches touch (Kubernetes' API types); any other list
# is replaced whole, as strategic merge does for lists without a merge key (e.g. tolerations).
MERGE_KEYS: dict[str, str] = {
    "containers": "name",
    "initContainers": "name",
    "env": "name",
    "volumes": "name",
    "volumeMounts": "mountPath",
    "imagePullSecrets": "name",
}


def _load_all(path: Path) -> list[dict[str, Any]]:
    with open(path, encoding="utf-8") as f:
        return [doc for doc in yaml.safe_load_all(f) if doc is not None]


def _kustomization(directory: Path, kind: str) -> dict[str, Any]:
    (doc,) = _load_all(directory / "kustomization.yaml")
    if doc.get("kind") != kind:
        raise RenderError(f"{directory}: expected a {kind}, found {doc.get('kind')}")
    return doc


def strategic_merge(target: Any, patch: Any) -> Any:
    """`patch` merged into `target` (neither is modified), Kubernetes strategic-merge style.

    Maps merge key by key, a null deletes the key; lists named in `MERGE_KEYS` merge item by
    item on their merge key (`_merge_list`); other lists and scalars are replaced.
    """
    if not (isinstance(target, dict) and isinstance(patch, dict)):
        return copy.deepcopy(patch)
    out = copy.deepcopy(target)
    for key, value in patch.items():
        if key.startswith("$"):
            raise RenderError(f"patch directive {key} is not implemented")
        if value is None:
            out.pop(key, None)
        elif key in MERGE_KEYS and isinstance(value, list) and key in out:
            out[key] = _merge_list(out[key], value, MERGE_KEYS[key])
        elif key in out:
            out[key] = strategic_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _merge_list(target: list[Any], patch: list[Any], key: str) -> list[Any]:
    """The patch's items (merged into the target's item of the same key) in the patch's
    order, then the target's other items: the order kustomize gives."""
    for item in [*target, *patch]:
        if not isinstance(item, dict) or key not in item:
            raise RenderError(f"a list item without its merge key {key!r}: {item!r}")
    originals = {item[key]: item for item in target}
    patched = [strategic_merge(originals.get(item[key], {}), item) for item in patch]
    keys = {item[key] for item in patch}
    return patched + [copy.deepcopy(item) for item in target if item[key] not in keys]


def _pod_containers(obj: Mapping[str, Any]) -> list[dict[str, Any]]:
    spec = obj.get("spec", {}).get("template", {}).get("spec", {})
    return [*spec.get("initContainers", []), *spec.get("containers", [])]


def _set_images(objects: list[dict[str, Any]], images: Iterable[Mapping[str, str]]) -> None:
    for image in images:
        if set(image) - {"name", "newName", "newTag"}:
            raise RenderError(f"images entry {image}: only name, newName and newTag")
        for obj in objects:
            for container in _pod_containers(obj):
                name, _, tag = container["image"].rpartition(":")
                if not name or "/" in tag:  # no tag (a registry port is not one)
                    name, tag = container["image"], ""
                if name != image["name"]:
                    continue
                name = image.get("newName", name)
                tag = image.get("newTag", tag)
                container["image"] = f"{name}:{tag}" if tag else name


def _build(kustomization: Mapping[str, Any], root: Path,
           objects: Sequence[dict[str, Any]] = ()) -> list[dict[str, Any]]:
    """Resources, then components, then patches, then images: kustomize's order."""
    unknown = set(kustomization) - KUSTOMIZATION_KEYS
    if unknown:
        raise RenderError(f"{root}: kustomization fields not implemented: {sorted(unknown)}")
    out = list(objects)
    for entry in kustomization.get("resources", []):
        path = root / entry
        if path.is_dir():
            out += _build(_kustomization(path, "Kustomization"), path)
        else:
            out += _load_all(path)
    for entry in kustomization.get("components", []):
        out = _build(_kustomization(root / entry, "Component"), root / entry, out)
    for entry in kustomization.get("patches", []):
        if set(entry) != {"path"}:
            raise RenderError(f"{root}: only patches given by path are implemented: {entry}")
        for patch in _load_all(root / entry["path"]):
            matches = [i for i, obj in enumerate(out) if _id(obj) == _id(patch)]
            if len(matches) != 1:
                raise RenderError(f"{root / entry['path']}: {len(matches)} targets for "
                                  f"{_id(patch)}")
            out[matches[0]] = strategic_merge(out[matches[0]], patch)
    _set_images(out, kustomization.get("images", []))
    ids = [_id(obj) for obj in out]
    if len(set(ids)) != len(ids):
        raise RenderError(f"{root}: duplicate objects {ids}")
    return out


def _id(obj: Mapping[str, Any]) -> tuple[str, str, str]:
    return obj["apiVersion"], obj["kind"], obj["metadata"]["name"]


def render(directory: Path, components: Iterable[Path] = ()) -> list[dict[str, Any]]:
    """The objects of the kustomization in `directory`, with extra `components` on top."""
    return _build({"resources": [str(directory)], "components": [str(c) for c in components]},
                  REPO)


# --------------------------------------------------------------------------------------------
# Reading the rendered objects


def _one(objects: Iterable[Mapping[str, Any]], kind: str) -> Mapping[str, Any]:
    (obj,) = [o for o in objects if o["kind"] == kind]
    return obj


def _container(objects: Iterable[Mapping[str, Any]]) -> Mapping[str, Any]:
    (container,) = [c for c in _one(objects, "Deployment")["spec"]["template"]["spec"]
                    ["containers"] if c["name"] == CONTAINER]
    return container


def _environment(objects: Sequence[Mapping[str, Any]]) -> dict[str, str]:
    """The container's environment: its ConfigMaps (envFrom), then its own `env`."""
    config_maps = {o["metadata"]["name"]: o for o in objects if o["kind"] == "ConfigMap"}
    container = _container(objects)
    env: dict[str, str] = {}
    for source in container.get("envFrom", []):
        if "configMapRef" in source:
            ref = source["configMapRef"]
            if ref["name"] in config_maps:
                env.update(config_maps[ref["name"]].get("data", {}))
            else:
                assert ref.get("optional"), f"ConfigMap {ref['name']} is not rendered"
        else:  # a Secret is created by hand; it must not be required
            assert source["secretRef"].get("optional") is True, source
    env.update({e["name"]: e["value"] for e in container.get("env", [])})
    return env


def unknown_settings(env: Mapping[str, str]) -> list[str]:
    """The UHMR_* names in `env` that are not fields of `Settings` (env prefix UHMR_)."""
    return sorted(name for name in env if name.startswith("UHMR_")
                  and name.removeprefix("UHMR_").lower() not in Settings.model_fields)


def _settings(env: Mapping[str, str], monkeypatch: pytest.MonkeyPatch) -> Settings:
    for name in list(os.environ):
        if name.startswith("UHMR_"):
            monkeypatch.delenv(name)
    for name, value in env.items():
        if name.startswith("UHMR_"):
            monkeypatch.setenv(name, value)
    return Settings()


_SUFFIXES = {"m": 1e-3, "k": 1e3, "M": 1e6, "G": 1e9, "T": 1e12,
             "Ki": 2**10, "Mi": 2**20, "Gi": 2**30, "Ti": 2**40}


def quantity(value: str | int | float) -> float:
    """A Kubernetes resource quantity as a number (cores, bytes, devices)."""
    match = re.fullmatch(r"(\d+(?:\.\d+)?)([a-zA-Z]*)", str(value))
    assert match and match.group(2) in {"", *_SUFFIXES}, value
    return float(match.group(1)) * _SUFFIXES.get(match.group(2), 1.0)


def memory_bound_mib(settings: Settings) -> float:
    """docs/service.md "Memory": the peak resident memory the admission limits allow."""
    crop = 3 * NETWORK_INPUT_PX**2 * 4
    extra = (2 * settings.max_inflight_bytes + settings.prepare_threads
             * settings.max_image_pixels * 3 + settings.max_inflight_views * crop)
    return WARM_RSS_MIB + extra / 2**20


def _port_number(container: Mapping[str, Any], port: int | str) -> int:
    if isinstance(port, int):
        return port
    (number,) = [p["containerPort"] for p in container["ports"] if p.get("name") == port]
    return int(number)


@pytest.fixture(scope="module", params=list(VARIANTS))
def variant(request: pytest.FixtureRequest) -> tuple[str, list[dict[str, Any]]]:
    directory, components = VARIANTS[request.param]
    return request.param, render(directory, components)


# --------------------------------------------------------------------------------------------
# The renderer and the validator themselves


@pytest.mark.skipif(shutil.which("kubectl") is None, reason="kubectl is not installed")
@pytest.mark.parametrize("name", list(VARIANTS))
def test_render_equals_kubectl_kustomize(name: str, tmp_path: Path) -> None:
    directory, components = VARIANTS[name]
    (tmp_path / "kustomization.yaml").write_text(yaml.safe_dump({
        "apiVersion": "kustomize.config.k8s.io/v1beta1", "kind": "Kustomization",
        "resources": [os.path.relpath(directory, tmp_path)],
        "components": [os.path.relpath(c, tmp_path) for c in components],
    }))
    result = subprocess.run(["kubectl", "kustomize", str(tmp_path)], capture_output=True,
                            text=True, timeout=60, check=True)
    theirs = sorted((d for d in yaml.safe_load_all(result.stdout) if d), key=_id)
    assert sorted(render(directory, components), key=_id) == theirs


def test_strategic_merge_follows_merge_keys_and_deletes_nulls() -> None:
    target = {"containers": [{"name": "a", "env": [{"name": "X", "value": "1"}], "args": ["p"]},
                             {"name": "b"}],
              "tolerations": [{"key": "t"}], "nodeSelector": {"n": "1"}, "gone": {"k": 1}}
    patch = {"containers": [{"name": "a", "env": [{"name": "Y", "value": "2"}], "args": ["q"]}],
             "tolerations": [{"key": "u"}], "nodeSelector": {"m": "2"}, "gone": None}
    assert strategic_merge(target, patch) == {
        "containers": [{"name": "a", "env": [{"name": "Y", "value": "2"},
                                             {"name": "X", "value": "1"}], "args": ["q"]},
                       {"name": "b"}],
        "tolerations": [{"key": "u"}], "nodeSelector": {"n": "1", "m": "2"}}
    assert target["containers"][0]["args"] == ["p"]  # the inputs are left alone


def test_render_refuses_what_it_does_not_implement(tmp_path: Path) -> None:
    (tmp_path / "cm.yaml").write_text("apiVersion: v1\nkind: ConfigMap\nmetadata: {name: c}\n")
    (tmp_path / "patch.yaml").write_text("apiVersion: v1\nkind: ConfigMap\nmetadata: {name: d}\n")
    kustomization = tmp_path / "kustomization.yaml"
    kustomization.write_text("kind: Kustomization\nresources: [cm.yaml]\n"
                             "configMapGenerator: [{name: x, literals: [A=1]}]\n")
    with pytest.raises(RenderError, match="configMapGenerator"):
        render(tmp_path)
    kustomization.write_text("kind: Kustomization\nresources: [cm.yaml]\n"
                             "patches: [{path: patch.yaml}]\n")
    with pytest.raises(RenderError, match="0 targets"):
        render(tmp_path)


@pytest.mark.parametrize("version", KUBERNETES_VERSIONS)
def test_every_object_validates_in_strict_mode(
        variant: tuple[str, list[dict[str, Any]]], version: str) -> None:
    name, objects = variant
    kinds = sorted(o["kind"] for o in objects)
    expected = ["ConfigMap", "Deployment", "HorizontalPodAutoscaler", "PodDisruptionBudget",
                "Service"]
    assert kinds == sorted(expected + (["PersistentVolumeClaim"] if "models" in name else []))
    for obj in objects:
        # validate returns the schema version it used: the pinned one, not an older fallback
        assert kubernetes_validate.validate(obj, version, strict=True) == version, _id(obj)


def test_the_validator_rejects_broken_manifests() -> None:
    objects = render(K8S / "base")
    deployment = copy.deepcopy(_one(objects, "Deployment"))
    container = deployment["spec"]["template"]["spec"]["containers"][0]
    container["readinesProbe"] = container.pop("readinessProbe")  # misspelled
    kubernetes_validate.validate(deployment, KUBERNETES_VERSIONS[0], strict=False)
    with pytest.raises(kubernetes_validate.ValidationError, match="readinesProbe"):
        kubernetes_validate.validate(deployment, KUBERNETES_VERSIONS[0], strict=True)
    config_map = copy.deepcopy(_one(objects, "ConfigMap"))
    config_map["data"]["UHMR_TORCH_THREADS"] = 2  # ConfigMap values are strings
    with pytest.raises(kubernetes_validate.ValidationError):
        kubernetes_validate.validate(config_map, KUBERNETES_VERSIONS[0], strict=True)


# --------------------------------------------------------------------------------------------
# What the manifests must agree on


def test_labels_and_selectors_are_consistent(variant: tuple[str, list[dict[str, Any]]]) -> None:
    _, objects = variant
    for obj in objects:
        labels = obj["metadata"].get("labels", {})
        assert labels.items() >= COMMON_LABELS.items(), _id(obj)
    deployment = _one(objects, "Deployment")
    selector = deployment["spec"]["selector"]["matchLabels"]
    assert selector.items() <= deployment["spec"]["template"]["metadata"]["labels"].items()
    assert _one(objects, "Service")["spec"]["selector"] == selector
    assert _one(objects, "PodDisruptionBudget")["spec"]["selector"]["matchLabels"] == selector
    for spread in deployment["spec"]["template"]["spec"]["topologySpreadConstraints"]:
        assert spread["labelSelector"]["matchLabels"] == selector


def test_ports_and_probes_match_the_image(variant: tuple[str, list[dict[str, Any]]]) -> None:
    _, objects = variant
    container = _container(objects)
    (exposed,) = re.findall(r"^EXPOSE\s+(\d+)\s*$", DOCKERFILE, flags=re.MULTILINE)
    assert [p["containerPort"] for p in container["ports"]] == [int(exposed)] == [8000]
    (port,) = _one(objects, "Service")["spec"]["ports"]
    assert port["port"] == 80
    assert _port_number(container, port["targetPort"]) == int(exposed)
    probes = {kind: container[kind]["httpGet"]
              for kind in ("startupProbe", "readinessProbe", "livenessProbe")}
    assert {kind: p["path"] for kind, p in probes.items()} == {
        "startupProbe": "/ready", "readinessProbe": "/ready", "livenessProbe": "/health"}
    assert all(_port_number(container, p["port"]) == int(exposed) for p in probes.values())
    # The startup probe allows at least the image HEALTHCHECK's start period for loading.
    (start_period,) = re.findall(r"--start-period=(\d+)s", DOCKERFILE)
    startup = container["startupProbe"]
    assert startup["periodSeconds"] * startup["failureThreshold"] >= int(start_period)


def test_hpa_scales_the_deployment_on_cpu(variant: tuple[str, list[dict[str, Any]]]) -> None:
    _, objects = variant
    deployment = _one(objects, "Deployment")
    hpa = _one(objects, "HorizontalPodAutoscaler")["spec"]
    assert hpa["scaleTargetRef"] == {"apiVersion": "apps/v1", "kind": "Deployment",
                                     "name": deployment["metadata"]["name"]}
    assert 1 <= hpa["minReplicas"] <= hpa["maxReplicas"]
    assert [m["resource"]["name"] for m in hpa["metrics"]] == ["cpu"]
    assert hpa["metrics"][0]["resource"]["target"]["type"] == "Utilization"
    assert "replicas" not in deployment["spec"]  # the HPA owns the count


def test_environment_names_only_real_settings(
        variant: tuple[str, list[dict[str, Any]]], monkeypatch: pytest.MonkeyPatch) -> None:
    _, objects = variant
    env = _environment(objects)
    assert unknown_settings(env) == []
    assert unknown_settings({"UHMR_MAX_INFLIGT_REQUESTS": "1", "UHMR_DEVICE": "cpu",
                             "OMP_NUM_THREADS": "2"}) == ["UHMR_MAX_INFLIGT_REQUESTS"]
    settings = _settings(env, monkeypatch)  # the values parse and pass the settings' checks
    assert settings.device == env["UHMR_DEVICE"]


def test_resources_fit_the_measured_memory_and_the_threads(
        variant: tuple[str, list[dict[str, Any]]], monkeypatch: pytest.MonkeyPatch) -> None:
    _, objects = variant
    resources = _container(objects)["resources"]
    requests, limits = resources["requests"], resources["limits"]
    assert set(requests) <= set(limits)
    for name, value in requests.items():
        assert quantity(value) <= quantity(limits[name]), name
    # CPU request = limit: the entrypoint sizes OpenMP to the quota; torch's threads follow it.
    assert quantity(requests["cpu"]) == quantity(limits["cpu"])
    settings = _settings(_environment(objects), monkeypatch)
    assert settings.torch_threads == quantity(limits["cpu"])
    assert quantity(requests["memory"]) >= BURST_PEAK_RSS_MIB * 2**20
    assert quantity(limits["memory"]) >= memory_bound_mib(settings) * 2**20


def test_shutdown_drains_requests_in_flight(
        variant: tuple[str, list[dict[str, Any]]], monkeypatch: pytest.MonkeyPatch) -> None:
    _, objects = variant
    pod = _one(objects, "Deployment")["spec"]["template"]["spec"]
    command = _container(objects)["lifecycle"]["preStop"]["exec"]["command"]
    assert command[0] == "sleep"
    settings = _settings(_environment(objects), monkeypatch)
    assert pod["terminationGracePeriodSeconds"] >= int(command[1]) + settings.request_timeout_s


def test_security_context_matches_the_image(variant: tuple[str, list[dict[str, Any]]]) -> None:
    _, objects = variant
    pod = _one(objects, "Deployment")["spec"]["template"]["spec"]
    container = _container(objects)
    (user,) = re.findall(r"^USER\s+(\d+):(\d+)\s*$", DOCKERFILE, flags=re.MULTILINE)
    context = pod["securityContext"]
    assert (str(context["runAsUser"]), str(context["runAsGroup"])) == user
    assert context["runAsNonRoot"] is True
    assert container["securityContext"]["readOnlyRootFilesystem"] is True
    assert container["securityContext"]["allowPrivilegeEscalation"] is False
    # /tmp (spooled uploads) is the one writable path, a disk-backed emptyDir.
    volumes = {v["name"]: v for v in pod["volumes"]}
    writable = [m for m in container["volumeMounts"] if not m.get("readOnly")]
    assert [m["mountPath"] for m in writable] == ["/tmp"]
    assert "medium" not in volumes[writable[0]["name"]]["emptyDir"]
    assert pod["enableServiceLinks"] is False  # no injected UHMR_SERVICE_* variables


def test_gpu_variant_requests_a_gpu_and_uses_cuda(
        variant: tuple[str, list[dict[str, Any]]]) -> None:
    name, objects = variant
    container = _container(objects)
    limits, requests = container["resources"]["limits"], container["resources"]["requests"]
    pod = _one(objects, "Deployment")["spec"]["template"]["spec"]
    env = _environment(objects)
    compose = yaml.safe_load((REPO / "docker-compose.yml").read_text())["services"]
    if name.startswith("cuda"):
        assert limits["nvidia.com/gpu"] == requests.get("nvidia.com/gpu", 1) == 1
        assert env["UHMR_DEVICE"] == "cuda:0"
        assert container["image"] == compose["uhmr-gpu"]["image"] == "uhmr-service:cuda"
        assert pod["nodeSelector"]
        assert {t["key"] for t in pod["tolerations"]} == {"nvidia.com/gpu"}
    else:
        assert "nvidia.com/gpu" not in limits
        assert env["UHMR_DEVICE"] == "cpu"
        assert container["image"] == compose["uhmr"]["image"] == "uhmr-service:cpu"
        assert "nodeSelector" not in pod and "tolerations" not in pod


def test_models_volume_is_optional_and_read_only(
        variant: tuple[str, list[dict[str, Any]]]) -> None:
    name, objects = variant
    pod = _one(objects, "Deployment")["spec"]["template"]["spec"]
    mounts = {m["mountPath"]: m for m in _container(objects)["volumeMounts"]}
    if "models" not in name:
        assert "/models" not in mounts  # the image serves its embedded body and demo model
        return
    assert mounts["/models"]["readOnly"] is True
    (volume,) = [v for v in pod["volumes"] if v["name"] == mounts["/models"]["name"]]
    claim = _one(objects, "PersistentVolumeClaim")
    assert volume["persistentVolumeClaim"] == {"claimName": claim["metadata"]["name"],
                                               "readOnly": True}
    assert set(claim["spec"]["accessModes"]) <= {"ReadOnlyMany", "ReadWriteMany"}
