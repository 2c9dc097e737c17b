/*
 * The one place DroneDAR calls libjpeg-turbo (built from source by the
 * mozjpeg-sys crate). libjpeg reports errors by calling error_exit, which
 * must not return; the library's own documented answer is setjmp/longjmp,
 * which only C can do. Doing it here keeps every libjpeg call behind a
 * setjmp, so no error unwinds through Rust frames (that would need
 * panic=unwind everywhere, fuzz builds included) and none exits the
 * process. Rust sees two plain functions that return a status code.
 */
#include <setjmp.h>
#include <stddef.h>
#include <stdio.h>
#include <string.h>

#include "jpeglib.h"
#include "jerror.h"

enum { DD_OK = 0, DD_ERROR = 1, DD_UNSUPPORTED = 2, DD_STOPPED = 3 };

typedef struct {
  struct jpeg_error_mgr pub;
  jmp_buf jump;
  int stopped;
  char msg[JMSG_LENGTH_MAX];
} dd_err;

/* The caller's stop check, polled through libjpeg's progress monitor: it is
 * called for every iMCU row of every scan while a progressive file is read
 * (all inside jpeg_start_decompress) and for every jpeg_read_scanlines call,
 * so a decode nobody waits for any more ends within one MCU row. */
typedef struct {
  struct jpeg_progress_mgr pub;
  int (*should_stop)(void *);
  void *ctx;
} dd_progress;

static void dd_progress_monitor(j_common_ptr cinfo) {
  dd_progress *p = (dd_progress *)cinfo->progress;
  if (p->should_stop != NULL && p->should_stop(p->ctx)) {
    dd_err *e = (dd_err *)cinfo->err;
    e->stopped = 1;
    longjmp(e->jump, 1);
  }
}

static void dd_error_exit(j_common_ptr cinfo) {
  dd_err *e = (dd_err *)cinfo->err;
  (*cinfo->err->format_message)(cinfo, e->msg);
  longjmp(e->jump, 1);
}

/* Warnings that mean the pixels are not what the camera encoded are errors:
 * a range estimated from a half-grey frame is worse than none. The rest
 * (stray bytes before a marker, odd JFIF versions) are harmless. */
static void dd_emit_message(j_common_ptr cinfo, int level) {
  if (level >= 0) return;
  switch (cinfo->err->msg_code) {
    case JWRN_HIT_MARKER:
    case JWRN_HUFF_BAD_CODE:
    case JWRN_JPEG_EOF:
    case JWRN_MUST_RESYNC:
    case JWRN_NOT_SEQUENTIAL:
      dd_error_exit(cinfo);
      break;
    default:
      cinfo->err->num_warnings++;
  }
}

static void dd_output_message(j_common_ptr cinfo) { (void)cinfo; }

static void dd_copy(char *dst, size_t dst_len, const char *src) {
  if (dst_len == 0) return;
  strncpy(dst, src, dst_len - 1);
  dst[dst_len - 1] = '\0';
}

static void dd_init(struct jpeg_decompress_struct *cinfo, dd_err *err) {
  memset(cinfo, 0, sizeof(*cinfo));
  cinfo->err = jpeg_std_error(&err->pub);
  err->pub.error_exit = dd_error_exit;
  err->pub.emit_message = dd_emit_message;
  err->pub.output_message = dd_output_message;
  err->stopped = 0;
  err->msg[0] = '\0';
}

/* What the whole-image decoder in Rust handles instead: colour spaces that
 * libjpeg cannot turn into RGB, arithmetic coding (not compiled in) and
 * 12-bit samples. */
static int dd_unsupported(const struct jpeg_decompress_struct *cinfo) {
  return cinfo->jpeg_color_space == JCS_CMYK || cinfo->jpeg_color_space == JCS_YCCK ||
         cinfo->arith_code || cinfo->data_precision != 8;
}

int dd_jpeg_info(const unsigned char *data, size_t len, unsigned *width, unsigned *height,
                 char *msg, size_t msg_len) {
  struct jpeg_decompress_struct cinfo;
  dd_err err;
  dd_init(&cinfo, &err);
  if (setjmp(err.jump)) {
    dd_copy(msg, msg_len, err.msg);
    jpeg_destroy_decompress(&cinfo);
    return DD_ERROR;
  }
  jpeg_create_decompress(&cinfo);
  jpeg_mem_src(&cinfo, data, (unsigned long)len);
  jpeg_read_header(&cinfo, TRUE);
  int status = dd_unsupported(&cinfo) ? DD_UNSUPPORTED : DD_OK;
  *width = cinfo.image_width;
  *height = cinfo.image_height;
  jpeg_destroy_decompress(&cinfo);
  return status;
}

/* Decodes the rows of `n_spans` half-open spans [y0, y1) (sorted, disjoint,
 * inside the image) into `out`, one after the other, RGB8, `width * 3`
 * bytes a row. `should_stop(ctx)` (may be NULL) is polled as the work goes;
 * once it returns non-zero the decode ends with DD_STOPPED. Rows between spans are skipped with jpeg_skip_scanlines:
 * their entropy-coded data must still be read (a JPEG without restart
 * markers cannot be entered in the middle), but no IDCT, upsampling or
 * colour conversion is spent on them. */
int dd_jpeg_rows(const unsigned char *data, size_t len, unsigned width, unsigned height,
                 const unsigned *spans, size_t n_spans, unsigned char *out, size_t out_len,
                 int (*should_stop)(void *), void *ctx, char *msg, size_t msg_len) {
  struct jpeg_decompress_struct cinfo;
  dd_err err;
  dd_progress progress;
  size_t need = 0, i;
  for (i = 0; i < n_spans; i++) {
    unsigned y0 = spans[2 * i], y1 = spans[2 * i + 1];
    if (y0 >= y1 || y1 > height || (i > 0 && y0 < spans[2 * i - 1])) {
      dd_copy(msg, msg_len, "row spans are not sorted, disjoint and inside the image");
      return DD_ERROR;
    }
    need += (size_t)(y1 - y0) * width * 3;
  }
  if (need != out_len) {
    dd_copy(msg, msg_len, "output buffer does not match the row spans");
    return DD_ERROR;
  }
  dd_init(&cinfo, &err);
  memset(&progress, 0, sizeof(progress));
  progress.pub.progress_monitor = dd_progress_monitor;
  progress.should_stop = should_stop;
  progress.ctx = ctx;
  if (setjmp(err.jump)) {
    dd_copy(msg, msg_len, err.stopped ? "stopped" : err.msg);
    jpeg_destroy_decompress(&cinfo);
    return err.stopped ? DD_STOPPED : DD_ERROR;
  }
  jpeg_create_decompress(&cinfo);
  cinfo.progress = &progress.pub;
  jpeg_mem_src(&cinfo, data, (unsigned long)len);
  jpeg_read_header(&cinfo, TRUE);
  if (dd_unsupported(&cinfo)) {
    jpeg_destroy_decompress(&cinfo);
    return DD_UNSUPPORTED;
  }
  if (cinfo.image_width != width || cinfo.image_height != height) {
    dd_copy(msg, msg_len, "image size differs from the size read before");
    jpeg_destroy_decompress(&cinfo);
    return DD_ERROR;
  }
  cinfo.out_color_space = JCS_RGB;
  jpeg_start_decompress(&cinfo);
  if (cinfo.output_components != 3 || cinfo.output_width != width ||
      cinfo.output_height != height) {
    dd_copy(msg, msg_len, "decoder output is not RGB at the image's size");
    jpeg_destroy_decompress(&cinfo);
    return DD_ERROR;
  }
  {
    JDIMENSION next = 0;
    unsigned char *dst = out;
    for (i = 0; i < n_spans; i++) {
      JDIMENSION y0 = spans[2 * i], y1 = spans[2 * i + 1];
      if (y0 > next) {
        if (jpeg_skip_scanlines(&cinfo, y0 - next) != y0 - next) {
          dd_copy(msg, msg_len, "could not skip to the requested rows");
          jpeg_destroy_decompress(&cinfo);
          return DD_ERROR;
        }
        next = y0;
      }
      while (next < y1) {
        JSAMPROW row = dst;
        if (jpeg_read_scanlines(&cinfo, &row, 1) != 1) {
          dd_copy(msg, msg_len, "decoder returned no row");
          jpeg_destroy_decompress(&cinfo);
          return DD_ERROR;
        }
        dst += (size_t)width * 3;
        next++;
      }
    }
  }
  /* The rows after the last span are never decoded: abort, not finish. */
  jpeg_abort_decompress(&cinfo);
  jpeg_destroy_decompress(&cinfo);
  return DD_OK;
}
