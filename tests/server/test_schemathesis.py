"""Property-based API test: schemathesis generates requests from our own OpenAPI
schema, valid (positive) and invalid (negative) ones, and sends them in-process (ASGI);
no request may get a 5xx, and every error must be our JSON error body. The store
holds one real demo, and a third strategy pins `demo_id` to it, so preview and edit
also run their real code paths (refinement with random k, method and seed).

(schemathesis' pytest plugin, `from_fixture`, fails on pytest 9 here, so every
operation's strategies are driven with hypothesis directly.)"""
from __future__ import annotations

import pytest

schemathesis = pytest.importorskip("schemathesis")
from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402
from schemathesis import GenerationMode  # noqa: E402

from server.api import create_app  # noqa: E402

#: Examples per API operation (about 20 operations).
MAX_EXAMPLES = 10


def test_no_server_errors(make_service, release_bytes) -> None:
    service = make_service(max_upload_bytes=300_000)
    demo_id = service.import_demo(release_bytes, "closelaptop.npy", "close_laptop").id
    schema = schemathesis.openapi.from_asgi("/openapi.json", create_app(service, token=None))
    failures: list[str] = []
    operations = 0
    for result in schema.get_all_operations():
        op = result.ok()
        operations += 1
        strategies = [op.as_strategy(GenerationMode.POSITIVE), op.as_strategy(GenerationMode.NEGATIVE)]
        if "{demo_id}" in op.path and op.method.upper() != "DELETE":  # keep the demo for the other operations
            strategies.append(op.as_strategy(GenerationMode.POSITIVE, path_parameters={"demo_id": demo_id}))

        @settings(max_examples=MAX_EXAMPLES, deadline=None, derandomize=True, database=None,
                  suppress_health_check=list(HealthCheck))
        @given(case=st.one_of(strategies))
        def check(case) -> None:
            response = case.call()
            where = f"{case.method} {case.formatted_path} query={case.query}"
            if response.status_code >= 500:
                failures.append(f"{where}: {response.status_code} {response.text[:200]}")
            elif response.status_code >= 400:
                body = response.json()
                if set(body) != {"error", "detail"} or not body["detail"]:
                    failures.append(f"{where}: error body {body}")

        check()
    assert operations >= 18
    assert not failures, "\n".join(failures[:10])
    assert service.health().status == "ok"
