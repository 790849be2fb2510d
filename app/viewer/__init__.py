"""The 3D viewer: a viser scene per browser tab of the jaw, its muscles, envelopes and stored evaluations.

Reached only through the API under `/viewer/` (app/api/viewer.py proxies viser's page, assets and WebSocket
after the API's own sign-in check); the viser server itself listens on 127.0.0.1 only
(`POSSELT_VIEWER_PORT`, default any free port) and is started by the first /viewer/ request.

URL contract (what the UI embeds as iframes; ids are the API's):

    /viewer/?subject=<subject_id>                      skull, mandible, hyoid, the 24 muscles, the subject's
                                                       reference envelope hull
    /viewer/?subject=<subject_id>&plans=<id>,<id>      + each plan's envelope hull overlaid, one colour per
                                                       plan, a legend and a show/hide toggle per hull
    /viewer/?evaluations=<id>,<id>                     playback of stored evaluations: side by side (default)
                                                       or overlaid, in sync, one timeline

At most 6 plans or evaluations. The caller sees only what their team may see: a subject, plan or evaluation
of another team is 404, a malformed query 422, no sign-in 401. A plan must be a plan on the subject named.

How the scene reaches the right tab: viser's client opens its WebSocket at the page URL without the query, so
GET /viewer/?… loads the scene (checking access), mints a ticket bound to the caller's credential (session
cookie or bearer token; 8 h, kept in memory) and returns viser's page with a one-line script that points the
client at /viewer/ws/<ticket>. The WebSocket is refused at the handshake (403) without a valid sign-in, from
another origin, or with a ticket minted for someone else. The proxy registers the scene with the viser server
under a one-use key and dials viser with it (`?k=<key>`); the viser connect callback builds that scene on the
client's own `client.scene` / `client.gui`, so tabs never share state. A connection without a key (a local
process dialling viser directly) is shown nothing and closed.

Scene: subject-frame mm (+x left, +y posterior, +z superior, +z up on screen). Muscles are lines from their
skull/hyoid end to their mandible end coloured by excitation (0 → 1 colour map, legend in the panel); removed
muscles are grey. Hulls: convex hull of the envelope's end points and boundary points, semi-transparent.

Playback (app/viewer/server.py `ClientView`): the protocol's accuracy and agility runs (the ROM run stores
only its final points), play/pause, speed 0.1-4×, a timeline slider, the current excitation (and tension, N) of
every muscle as bars, the incisor's whole trace and its current point. 30 frames/s.

Jaw pose: the stored trajectories hold the incisor position, 24 excitations and 24 tensions per 10 ms step,
not the jaw's pose. The pose is reconstructed by replaying the recorded excitations through the same MuJoCo
model (the evaluation's plan applied to its subject) from ICP, 10 physics steps per recorded step as the env
does; the physics is deterministic, so the replayed incisor matches the recorded one (the worst discrepancy is
computed, and a note appears in the panel when it exceeds 0.05 mm).
"""
