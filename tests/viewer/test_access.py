"""Who may open the viewer: the same sign-in as the API for its page, its assets and its WebSocket, and only
what the caller's team may see. The viser server behind the proxy shows nothing to a connection the proxy
did not register."""

from __future__ import annotations

import pytest
import websockets

from tests.viewer import wire


def _ws_url(live, ticket: str) -> str:
    return live.base_url.replace("http://", "ws://") + f"/viewer/ws/{ticket}"


def _ticket(client, query: str) -> str:
    page = client.get(f"/viewer/?{query}")
    assert page.status_code == 200, page.text[:300]
    return wire.ticket_of(page.text)


def _refused_status(url: str, **kwargs) -> int:
    with pytest.raises(websockets.exceptions.InvalidStatus) as refused:
        with wire.connect(url, **kwargs):
            pass
    return refused.value.response.status_code


def test_viewer_page_assets_and_status_refuse_a_caller_without_sign_in(live):
    import httpx

    for path in ("/viewer/?subject=1", "/viewer/status.json", "/viewer/favicon.ico", "/viewer?subject=1"):
        reply = httpx.get(live.base_url + path, follow_redirects=True)
        assert reply.status_code == 401, (path, reply.status_code)


def test_viewer_websocket_refuses_the_handshake_without_sign_in(live):
    alice = live.signed_in("alice")
    ticket = _ticket(alice, "subject=1")
    before = live.viewer.client_count()
    assert _refused_status(_ws_url(live, ticket)) == 403
    assert _refused_status(_ws_url(live, ticket), cookie="not-a-session") == 403
    assert live.viewer.client_count() == before


def test_viewer_websocket_refuses_a_ticket_minted_for_someone_else_or_made_up(live):
    alice, carl = live.signed_in("alice"), live.signed_in("carl")
    ticket = _ticket(alice, "subject=1")
    assert _refused_status(_ws_url(live, ticket), cookie=carl.cookies["posselt_session"]) == 403
    assert _refused_status(_ws_url(live, "made-up"), cookie=alice.cookies["posselt_session"]) == 403


def test_viewer_websocket_refuses_a_page_of_another_origin(live):
    alice = live.signed_in("alice")
    ticket = _ticket(alice, "subject=1")
    cookie = alice.cookies["posselt_session"]
    assert _refused_status(_ws_url(live, ticket), cookie=cookie, origin="http://evil.example") == 403


def test_viewer_shows_an_evaluation_only_to_its_team(live):
    evaluation_id = live.evaluation_ids[0]
    assert live.signed_in("carl").get(f"/viewer/?evaluations={evaluation_id}").status_code == 404
    assert live.signed_in("alice").get(f"/viewer/?evaluations={evaluation_id}").status_code == 200


def test_viewer_rejects_a_query_it_cannot_show_naming_the_parameter(live):
    alice = live.signed_in("alice")
    for query, field in (("", "subject"), ("subject=abc", "subject"), ("subject=1&evaluations=1", "evaluations"),
                         ("subject=1&plans=1,x", "plans"), ("evaluations=1,2,3,4,5,6,7", "evaluations")):  # fmt: skip
        reply = alice.get(f"/viewer/?{query}")
        assert reply.status_code == 422, (query, reply.status_code)
        assert field in reply.text, (query, reply.text)
    assert alice.get("/viewer/?subject=999999").status_code == 404


def test_viewer_page_may_be_framed_by_the_same_origin_only(live):
    reply = live.signed_in("alice").get("/viewer/?subject=1")
    assert reply.headers["x-frame-options"] == "SAMEORIGIN"
    assert "frame-ancestors 'self'" in reply.headers["content-security-policy"]


def test_viser_port_shows_nothing_to_a_connection_the_proxy_did_not_register(live):
    live.signed_in("alice").get("/viewer/?subject=1")  # viser is running
    before = live.viewer.client_count()
    with wire.connect(f"ws://127.0.0.1:{live.viewer.port}/") as ws:
        ws.send(wire.camera_message())
        messages = []
        with pytest.raises(websockets.exceptions.ConnectionClosed):
            while True:
                messages.extend(wire.decode(ws.recv(timeout=20)))
    assert not wire.names(messages, "MeshMessage"), "a connection without a key was sent the bones"
    assert live.viewer.client_count() == before


def test_an_open_viewer_is_closed_once_its_session_ends(live):
    alice = live.signed_in("alice")
    ticket = _ticket(alice, "subject=1")
    state = live.app.state.viewer
    state.recheck_s = 0.2  # the proxy's check of the session, normally every 30 s
    try:
        with wire.connect(_ws_url(live, ticket), cookie=alice.cookies["posselt_session"]) as ws:
            ws.send(wire.camera_message())
            wire.collect(ws, 30, until=lambda m: "/hulls/0" in wire.names(m))
            csrf = alice.get("/api/v1/auth/me").json()["csrf_token"]
            assert alice.post("/api/v1/auth/logout", headers={"X-CSRF-Token": csrf}).status_code == 204
            with pytest.raises(websockets.exceptions.ConnectionClosed) as closed:
                while True:
                    ws.recv(timeout=30)
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 4401
    finally:
        state.recheck_s = 30.0
