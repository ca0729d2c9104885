//! Uploads, meshes, sequences and their frames.

use super::{Db, Engine, PageBounds, in_transaction, on_read};

/// The columns of a [`MeshRow`].
const MESH_COLUMNS: &str = "m.seq, m.id, m.name, m.vertex_count, m.triangle_count, m.bbox, \
     m.created_at, u.content_type, u.size_bytes, u.sha256";

/// A mesh with its upload's description.
#[derive(Debug, Clone, sqlx::FromRow)]
pub struct MeshRow {
    /// Its place in the listing order.
    pub seq: i64,
    pub id: String,
    pub name: Option<String>,
    pub vertex_count: i64,
    pub triangle_count: i64,
    /// `{"min": [x, y, z], "max": [x, y, z]}`.
    pub bbox: String,
    pub created_at: String,
    pub content_type: String,
    pub size_bytes: i64,
    pub sha256: String,
}

/// A request body to keep, byte for byte.
#[derive(Debug)]
pub struct NewUpload<'a> {
    pub id: &'a str,
    pub content_type: &'a str,
    pub sha256: &'a str,
    pub bytes: &'a [u8],
}

/// A mesh to store with its upload.
#[derive(Debug)]
pub struct NewMesh<'a> {
    pub id: &'a str,
    pub owner: &'a str,
    pub name: Option<&'a str>,
    pub upload: NewUpload<'a>,
    pub vertex_count: i64,
    pub triangle_count: i64,
    /// `{"min": [x, y, z], "max": [x, y, z]}`.
    pub bbox: &'a str,
    pub created_at: &'a str,
}

/// A parsed frame to store.
#[derive(Debug)]
pub struct NewFrame<'a> {
    pub time: f64,
    pub point_count: i64,
    /// Little-endian f32 x, y, z per point.
    pub points: Vec<u8>,
    /// Which of the uploads holds it.
    pub upload: &'a str,
}

/// A sequence to store: its uploads (the JSON document, or one per multipart part), and
/// its frames.
#[derive(Debug)]
pub struct NewSequence<'a> {
    pub id: &'a str,
    pub owner: &'a str,
    pub name: Option<&'a str>,
    pub uploads: &'a [NewUpload<'a>],
    /// The upload of the JSON document that created it (none for multipart).
    pub document: Option<&'a str>,
    pub frames: &'a [NewFrame<'a>],
    pub created_at: &'a str,
}

/// A sequence's head (without its frames).
#[derive(Debug, Clone, sqlx::FromRow)]
pub struct SequenceRow {
    /// Its place in the listing order.
    pub seq: i64,
    pub id: String,
    pub name: Option<String>,
    pub frame_count: i64,
    pub created_at: String,
}

/// A stored frame's description.
#[derive(Debug, Clone, sqlx::FromRow)]
pub struct FrameHead {
    pub point_count: i64,
    pub time: f64,
}

/// An upload's description.
#[derive(Debug, Clone, sqlx::FromRow)]
pub struct UploadRow {
    pub id: String,
    pub content_type: String,
    pub size_bytes: i64,
    pub sha256: String,
    pub created_at: String,
}

/// What became of a deletion.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Deleted {
    /// Gone, with its uploads.
    Yes,
    /// No such resource of this owner.
    NotFound,
    /// This many queued or running jobs use it; nothing was deleted.
    InUse(i64),
}

/// What became of an append.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Appended {
    /// Stored as the frame of this index.
    Yes(i64),
    /// No such sequence of this owner.
    NotFound,
    /// Another frame was appended since the caller looked.
    Raced,
}

/// Inserts `$upload` (a [`NewUpload`]) of `$owner`, created `$now`, within `$tx` (a macro,
/// so that it type-checks with either engine's transaction).
macro_rules! insert_upload {
    ($tx:ident, $owner:expr, $upload:expr, $now:expr) => {{
        let u: &NewUpload = $upload;
        sqlx::query(
            "INSERT INTO uploads (id, owner, content_type, sha256, size_bytes, bytes, \
             created_at) VALUES ($1, $2, $3, $4, $5, $6, $7)",
        )
        .bind(u.id)
        .bind($owner)
        .bind(u.content_type)
        .bind(u.sha256)
        .bind(u.bytes.len() as i64)
        .bind(u.bytes)
        .bind($now)
        .execute(&mut *$tx)
        .await?;
    }};
}

/// Inserts `$frame` (a [`NewFrame`]) as frame `$index` of sequence `$id` within `$tx`.
macro_rules! insert_frame {
    ($tx:ident, $id:expr, $index:expr, $frame:expr) => {{
        let f: &NewFrame = $frame;
        sqlx::query(
            "INSERT INTO frames (sequence_id, idx, time, point_count, points, upload_id) \
             VALUES ($1, $2, $3, $4, $5, $6)",
        )
        .bind($id)
        .bind($index)
        .bind(f.time)
        .bind(f.point_count)
        .bind(&f.points)
        .bind(f.upload)
        .execute(&mut *$tx)
        .await?;
    }};
}

impl Db {
    /// Stores a mesh and its upload in one transaction.
    ///
    /// # Errors
    /// When the store cannot be written.
    pub async fn insert_mesh(&self, m: &NewMesh<'_>) -> Result<(), sqlx::Error> {
        in_transaction!(self, |tx, _engine| {
            insert_upload!(tx, m.owner, &m.upload, m.created_at);
            sqlx::query(
                "INSERT INTO meshes (id, owner, name, upload_id, vertex_count, triangle_count, \
                 bbox, created_at) VALUES ($1, $2, $3, $4, $5, $6, $7, $8)",
            )
            .bind(m.id)
            .bind(m.owner)
            .bind(m.name)
            .bind(m.upload.id)
            .bind(m.vertex_count)
            .bind(m.triangle_count)
            .bind(m.bbox)
            .bind(m.created_at)
            .execute(&mut *tx)
            .await?;
            tx.commit().await
        })
    }

    /// The mesh `id` of `owner`.
    ///
    /// # Errors
    /// When the store cannot be read.
    pub async fn find_mesh(&self, owner: &str, id: &str) -> Result<Option<MeshRow>, sqlx::Error> {
        let sql = format!(
            "SELECT {MESH_COLUMNS} FROM meshes m JOIN uploads u ON u.id = m.upload_id \
             WHERE m.id = $1 AND m.owner = $2"
        );
        on_read!(self, |p| sqlx::query_as(&sql)
            .bind(id)
            .bind(owner)
            .fetch_optional(p)
            .await)
    }

    /// A page of `owner`'s meshes.
    ///
    /// # Errors
    /// When the store cannot be read.
    pub async fn list_meshes(
        &self,
        owner: &str,
        page: PageBounds,
    ) -> Result<Vec<MeshRow>, sqlx::Error> {
        let sql = format!(
            "SELECT {MESH_COLUMNS} FROM meshes m JOIN uploads u ON u.id = m.upload_id \
             WHERE m.owner = $1 AND {} LIMIT $3",
            page.sql("m.seq", "$2")
        );
        on_read!(self, |p| sqlx::query_as(&sql)
            .bind(owner)
            .bind(page.after)
            .bind(page.limit)
            .fetch_all(p)
            .await)
    }

    /// `(content type, bytes)` of `owner`'s mesh `id` as uploaded.
    ///
    /// # Errors
    /// When the store cannot be read.
    pub async fn mesh_content(
        &self,
        owner: &str,
        id: &str,
    ) -> Result<Option<(String, Vec<u8>)>, sqlx::Error> {
        on_read!(self, |p| sqlx::query_as(
            "SELECT u.content_type, u.bytes FROM meshes m JOIN uploads u ON u.id = m.upload_id \
             WHERE m.id = $1 AND m.owner = $2",
        )
        .bind(id)
        .bind(owner)
        .fetch_optional(p)
        .await)
    }

    /// Deletes `owner`'s mesh `id` and its upload, unless a queued or running job uses it.
    ///
    /// # Errors
    /// When the store cannot be written.
    pub async fn delete_mesh(&self, owner: &str, id: &str) -> Result<Deleted, sqlx::Error> {
        in_transaction!(self, |tx, engine| {
            let lock = engine.row_lock(" FOR UPDATE");
            let upload: Option<String> = sqlx::query_scalar(&format!(
                "SELECT upload_id FROM meshes WHERE id = $1 AND owner = $2{lock}"
            ))
            .bind(id)
            .bind(owner)
            .fetch_optional(&mut *tx)
            .await?;
            let Some(upload) = upload else {
                return Ok(Deleted::NotFound);
            };
            let busy: i64 = sqlx::query_scalar(
                "SELECT COUNT(*) FROM jobs WHERE mesh_id = $1 AND status IN ('queued', 'running')",
            )
            .bind(id)
            .fetch_one(&mut *tx)
            .await?;
            if busy > 0 {
                return Ok(Deleted::InUse(busy));
            }
            sqlx::query("DELETE FROM meshes WHERE id = $1")
                .bind(id)
                .execute(&mut *tx)
                .await?;
            sqlx::query("DELETE FROM uploads WHERE id = $1")
                .bind(&upload)
                .execute(&mut *tx)
                .await?;
            tx.commit().await?;
            Ok(Deleted::Yes)
        })
    }

    /// Stores a sequence with its uploads and frames in one transaction.
    ///
    /// # Errors
    /// When the store cannot be written.
    pub async fn insert_sequence(&self, s: &NewSequence<'_>) -> Result<(), sqlx::Error> {
        in_transaction!(self, |tx, _engine| {
            for u in s.uploads {
                insert_upload!(tx, s.owner, u, s.created_at);
            }
            sqlx::query(
                "INSERT INTO sequences (id, owner, name, frame_count, upload_id, created_at) \
                 VALUES ($1, $2, $3, $4, $5, $6)",
            )
            .bind(s.id)
            .bind(s.owner)
            .bind(s.name)
            .bind(s.frames.len() as i64)
            .bind(s.document)
            .bind(s.created_at)
            .execute(&mut *tx)
            .await?;
            for (i, f) in s.frames.iter().enumerate() {
                insert_frame!(tx, s.id, i as i64, f);
            }
            tx.commit().await
        })
    }

    /// Appends `frame` (held by `upload`) to `owner`'s sequence `id` as frame `expected`,
    /// if the sequence still has `expected` frames; one transaction.
    ///
    /// # Errors
    /// When the store cannot be written.
    pub async fn append_frame(
        &self,
        owner: &str,
        id: &str,
        expected: i64,
        upload: &NewUpload<'_>,
        frame: &NewFrame<'_>,
        now: &str,
    ) -> Result<Appended, sqlx::Error> {
        in_transaction!(self, |tx, _engine| {
            // The row lock (PostgreSQL) or the write lock (SQLite) orders concurrent appends.
            let count: Option<i64> = sqlx::query_scalar(
                "UPDATE sequences SET frame_count = frame_count + 1 \
                 WHERE id = $1 AND owner = $2 RETURNING frame_count",
            )
            .bind(id)
            .bind(owner)
            .fetch_optional(&mut *tx)
            .await?;
            match count {
                None => return Ok(Appended::NotFound),
                Some(c) if c != expected + 1 => return Ok(Appended::Raced),
                Some(_) => {}
            }
            insert_upload!(tx, owner, upload, now);
            insert_frame!(tx, id, expected, frame);
            tx.commit().await?;
            Ok(Appended::Yes(expected))
        })
    }

    /// The frame count of `owner`'s sequence `id`.
    ///
    /// # Errors
    /// When the store cannot be read.
    pub async fn frame_count(&self, owner: &str, id: &str) -> Result<Option<i64>, sqlx::Error> {
        on_read!(self, |p| sqlx::query_scalar(
            "SELECT frame_count FROM sequences WHERE id = $1 AND owner = $2"
        )
        .bind(id)
        .bind(owner)
        .fetch_optional(p)
        .await)
    }

    /// The time of the last frame of sequence `id`.
    ///
    /// # Errors
    /// When the store cannot be read.
    pub async fn last_frame_time(&self, id: &str) -> Result<Option<f64>, sqlx::Error> {
        on_read!(self, |p| sqlx::query_scalar(
            "SELECT time FROM frames WHERE sequence_id = $1 ORDER BY idx DESC LIMIT 1"
        )
        .bind(id)
        .fetch_optional(p)
        .await)
    }

    /// The head of `owner`'s sequence `id`.
    ///
    /// # Errors
    /// When the store cannot be read.
    pub async fn find_sequence(
        &self,
        owner: &str,
        id: &str,
    ) -> Result<Option<SequenceRow>, sqlx::Error> {
        on_read!(self, |p| sqlx::query_as(
            "SELECT seq, id, name, frame_count, created_at FROM sequences \
             WHERE id = $1 AND owner = $2",
        )
        .bind(id)
        .bind(owner)
        .fetch_optional(p)
        .await)
    }

    /// A page of `owner`'s sequences (heads).
    ///
    /// # Errors
    /// When the store cannot be read.
    pub async fn list_sequences(
        &self,
        owner: &str,
        page: PageBounds,
    ) -> Result<Vec<SequenceRow>, sqlx::Error> {
        let sql = format!(
            "SELECT seq, id, name, frame_count, created_at FROM sequences \
             WHERE owner = $1 AND {} LIMIT $3",
            page.sql("seq", "$2")
        );
        on_read!(self, |p| sqlx::query_as(&sql)
            .bind(owner)
            .bind(page.after)
            .bind(page.limit)
            .fetch_all(p)
            .await)
    }

    /// Point counts and times of sequence `id`'s frames, in order.
    ///
    /// # Errors
    /// When the store cannot be read.
    pub async fn frame_heads(&self, id: &str) -> Result<Vec<FrameHead>, sqlx::Error> {
        on_read!(self, |p| sqlx::query_as(
            "SELECT point_count, time FROM frames WHERE sequence_id = $1 ORDER BY idx"
        )
        .bind(id)
        .fetch_all(p)
        .await)
    }

    /// The uploads that made sequence `id`, in upload order.
    ///
    /// # Errors
    /// When the store cannot be read.
    pub async fn sequence_uploads(&self, id: &str) -> Result<Vec<UploadRow>, sqlx::Error> {
        let order = match self.engine() {
            Engine::Sqlite => "u.rowid",
            Engine::Postgres => "u.seq",
        };
        let sql = format!(
            "SELECT u.id, u.content_type, u.size_bytes, u.sha256, u.created_at FROM uploads u \
             WHERE u.id IN (SELECT upload_id FROM frames WHERE sequence_id = $1) \
                OR u.id = (SELECT upload_id FROM sequences WHERE id = $1) \
             ORDER BY {order}"
        );
        on_read!(self, |p| sqlx::query_as(&sql).bind(id).fetch_all(p).await)
    }

    /// `(time, points)` of frame `index` of `owner`'s sequence `id`.
    ///
    /// # Errors
    /// When the store cannot be read.
    pub async fn stored_frame(
        &self,
        owner: &str,
        id: &str,
        index: i64,
    ) -> Result<Option<(f64, Vec<u8>)>, sqlx::Error> {
        on_read!(self, |p| sqlx::query_as(
            "SELECT f.time, f.points FROM frames f JOIN sequences s ON s.id = f.sequence_id \
             WHERE s.id = $1 AND s.owner = $2 AND f.idx = $3",
        )
        .bind(id)
        .bind(owner)
        .bind(index)
        .fetch_optional(p)
        .await)
    }

    /// Deletes `owner`'s sequence `id` with its frames and uploads, unless a queued or
    /// running job uses it.
    ///
    /// # Errors
    /// When the store cannot be written.
    pub async fn delete_sequence(&self, owner: &str, id: &str) -> Result<Deleted, sqlx::Error> {
        in_transaction!(self, |tx, engine| {
            let lock = engine.row_lock(" FOR UPDATE");
            let exists: Option<i64> = sqlx::query_scalar(&format!(
                "SELECT seq FROM sequences WHERE id = $1 AND owner = $2{lock}"
            ))
            .bind(id)
            .bind(owner)
            .fetch_optional(&mut *tx)
            .await?;
            if exists.is_none() {
                return Ok(Deleted::NotFound);
            }
            let busy: i64 = sqlx::query_scalar(
                "SELECT COUNT(*) FROM jobs WHERE sequence_id = $1 \
                 AND status IN ('queued', 'running')",
            )
            .bind(id)
            .fetch_one(&mut *tx)
            .await?;
            if busy > 0 {
                return Ok(Deleted::InUse(busy));
            }
            let uploads: Vec<String> = sqlx::query_scalar(
                "SELECT upload_id FROM frames WHERE sequence_id = $1 \
                 UNION SELECT upload_id FROM sequences WHERE id = $1 AND upload_id IS NOT NULL",
            )
            .bind(id)
            .fetch_all(&mut *tx)
            .await?;
            sqlx::query("DELETE FROM frames WHERE sequence_id = $1")
                .bind(id)
                .execute(&mut *tx)
                .await?;
            sqlx::query("DELETE FROM sequences WHERE id = $1")
                .bind(id)
                .execute(&mut *tx)
                .await?;
            for u in uploads {
                sqlx::query("DELETE FROM uploads WHERE id = $1")
                    .bind(&u)
                    .execute(&mut *tx)
                    .await?;
            }
            tx.commit().await?;
            Ok(Deleted::Yes)
        })
    }
}
