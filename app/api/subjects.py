"""Subjects: list, read, their envelope; import is the importer's (a later issue)."""

from __future__ import annotations

import json
from typing import Annotated

from fastapi import APIRouter, Path, Query, Request
from fastapi.responses import FileResponse, JSONResponse

from app.api import present, schemas
from app.api.deps import DB, Paging, Principal, json_with_etag, page
from app.jobs import submit
from app.store import files, results, subjects
from app.store.errors import NotFound

router = APIRouter(tags=["subjects"])
IdPath = Annotated[int, Path(ge=1, le=2**31 - 1)]


@router.get("/subjects", response_model=schemas.Page[schemas.SubjectOut])
async def list_subjects(
    request: Request,
    actor: Principal,
    session: DB,
    paging: Paging,
    code: Annotated[str | None, Query(max_length=64, description="exact pseudonymous code")] = None,
):
    """Your team's subjects and the shared ones (the reference jaw)."""
    rows, total = subjects.list_subjects(session, actor, code=code, limit=paging.limit, offset=paging.offset)
    return json_with_etag(request, page([present.subject_out(r) for r in rows], total, paging))


@router.post("/subjects/import", status_code=501, response_model=schemas.Message, responses={501: {}})
def import_subject(actor: Principal):
    """Not yet: importing a patient's meshes and landmarks arrives with the importer (app/subjects), with the
    same validation as the admin CLI."""
    return JSONResponse(
        status_code=501,
        content={"detail": "subject import is not implemented yet (it arrives with the mesh/landmark importer)"},
    )


@router.get("/subjects/{subject_id}", response_model=schemas.SubjectDetail)
async def get_subject(subject_id: IdPath, request: Request, actor: Principal, session: DB):
    row = subjects.get_subject(session, actor, subject_id)
    detail = schemas.SubjectDetail(
        **present.subject_out(row).model_dump(),
        model=json.loads(row.model_json),
        meshes=subjects.mesh_shas(session, row),
    )
    return json_with_etag(request, detail)


@router.get(
    "/subjects/{subject_id}/meshes/{body}.stl",
    response_class=FileResponse,
    responses={200: {"content": {"model/stl": {}}}},
)
def subject_mesh(subject_id: IdPath, body: Annotated[str, Path(pattern="^(skull|jaw|hyoid)$")], actor: Principal,
                 session: DB):  # fmt: skip
    """One bone's mesh (binary STL, subject-frame mm), from the content-addressed file store."""
    row = subjects.get_subject(session, actor, subject_id)
    sha = subjects.mesh_shas(session, row).get(body)
    if sha is None:
        raise NotFound(f"subject {subject_id}: no {body} mesh stored")
    path = files.blob_path(sha)
    if not path.exists():
        raise NotFound(f"subject {subject_id}: its {body} mesh is missing from the file store")
    return FileResponse(path, media_type="model/stl", filename=f"subject-{subject_id}-{body}.stl")


@router.get("/subjects/{subject_id}/envelope", responses={404: {}})
def subject_envelope(subject_id: IdPath, request: Request, actor: Principal, session: DB):
    """The subject's envelope of motion (subject-frame mm): end points, displacements, boundary, hull volume."""
    row = subjects.get_subject(session, actor, subject_id)
    data = results.envelope_for_model(session, subjects.model_of(row))
    if data is None:
        return JSONResponse(
            status_code=404,
            content={"detail": f"the envelope of subject {subject_id} is not computed yet; "
                     f"POST /api/v1/subjects/{subject_id}/envelope queues it (minutes)"},
        )  # fmt: skip
    return json_with_etag(request, data)


@router.post("/subjects/{subject_id}/envelope", status_code=202, responses={200: {}})
def queue_subject_envelope(subject_id: IdPath, actor: Principal, session: DB):
    row = subjects.get_subject(session, actor, subject_id)
    job = submit.queue_subject_envelope(session, actor, row)
    if job is None:
        return JSONResponse(status_code=200, content={"detail": "already computed", "job": None})
    return {"detail": "queued", "job": present.job_out(job).model_dump(mode="json")}
