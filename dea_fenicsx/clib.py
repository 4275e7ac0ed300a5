"""C helpers of dea-fenicsx, compiled once per machine with cffi and cached.

The loops that numpy cannot vectorise well (over cells calling an FFCx kernel, over the
lambda3 dofs of the condensation, over the nodes of an elimination) are C here:
``dea_fenicsx.assembly``, ``dea_fenicsx.state`` and ``dea_fenicsx.elimination`` call them
through :func:`library` with :func:`pointer`s to their numpy arrays. The library is built
like FFCx builds its kernels, on first use, into ``$XDG_CACHE_HOME/dea-fenicsx`` (default
``~/.cache/dea-fenicsx``; a folder in the temporary directory if that cannot be written),
named by the hash of its source, and loaded from there afterwards.
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import os
import tempfile
from pathlib import Path

import cffi
import numpy as np

__all__ = ["ffi", "library", "pointer"]

_CDEF = """
void assemble_matrix(uintptr_t kernel, int64_t ncells, int ndofs, int64_t ncoeffs,
                     const uintptr_t* sources, const int8_t* source_of,
                     const int32_t* gather, const double* constants, const double* coords,
                     int64_t ncoords, const int32_t* positions, const int8_t* keep,
                     double* values, double* scratch);
void assemble_vector(uintptr_t kernel, int64_t ncells, int ndofs, int64_t ncoeffs,
                     const uintptr_t* sources, const int8_t* source_of,
                     const int32_t* gather, const double* constants, const double* coords,
                     int64_t ncoords, const int32_t* dofs, double* values, double* scratch);
void condense_cells(int64_t nuu, const int32_t* uu, int64_t nl, int m, const double* a,
                    const int32_t* ll, const int32_t* p_ul, const int32_t* p_lu,
                    const int32_t* spos, const int32_t* q_ul, const int32_t* q_lu, double* s,
                    double* kul, double* klu, double* b, double* dinv);
void eliminate_nodes(int64_t nodes, int m, const double* s, const int32_t* ee,
                     const int32_t* ek, const int32_t* ke, int64_t nkk, const int32_t* kk,
                     const int32_t* kk_in, const int32_t* fill, int64_t nvalues,
                     double* inv, double* s_ek, double* s_ke, double* values);
void reduce_nodes(int64_t nodes, int m, const double* inv, const double* s_ke,
                  const int32_t* eliminated, const int32_t* neighbours, int64_t nkept,
                  const int32_t* kept, const double* r, double* reduced);
void expand_nodes(int64_t nodes, int m, const double* inv, const double* s_ek,
                  const int32_t* eliminated, const int32_t* neighbours, int64_t nkept,
                  const int32_t* kept, const double* r, const double* x_kept, double* x);
void* subdomain_create(void);
void subdomain_free(void* handle);
int subdomain_analyse(void* handle, int64_t n, const int32_t* indptr, const int32_t* indices,
                      int64_t ninterior, const int32_t* order);
int subdomain_factorise(void* handle, const double* values, double* lc);
int subdomain_forward(void* handle, const double* b, double* y);
int subdomain_backward(void* handle, const double* y, double* x);
"""

_SOURCE = r"""
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include <cholmod.h>

typedef void (*kernel_t)(double*, const double*, const double*, const double*, const int*,
                         const uint8_t*);

#define MAX_COEFFS 256

/* The coefficients of cell c as DOLFINx packs them: entry j is value gather[c, j] of the
   array at address sources[source_of[j]] (so no packed copy of them all is made) */
static inline void pack(int64_t c, int64_t ncoeffs, const uintptr_t* sources,
                        const int8_t* source_of, const int32_t* gather, double* w)
{
  const int32_t* g = gather + c * ncoeffs;
  for (int64_t j = 0; j < ncoeffs; ++j)
    w[j] = ((const double*)sources[source_of[j]])[g[j]];
}

/* The element tensor (size entries) of cell c into scratch, w the coefficients' room */
static inline void tabulate_cell(uintptr_t kernel, int64_t c, int64_t ncoeffs,
                                 const uintptr_t* sources, const int8_t* source_of,
                                 const int32_t* gather, const double* constants,
                                 const double* coords, int64_t ncoords, int64_t size,
                                 double* w, double* scratch)
{
  pack(c, ncoeffs, sources, source_of, gather, w);
  memset(scratch, 0, size * sizeof(double));
  ((kernel_t)kernel)(scratch, w, constants, coords + c * ncoords, NULL, NULL);
}

/* keep[c * ndofs + i] = 0 for a dof with a Dirichlet condition: its row and column are
   left out, as DOLFINx zeroes them in the element tensor. Without positions, the element
   tensors go one after the other (a coordinate list). */
void assemble_matrix(uintptr_t kernel, int64_t ncells, int ndofs, int64_t ncoeffs,
                     const uintptr_t* sources, const int8_t* source_of,
                     const int32_t* gather, const double* constants, const double* coords,
                     int64_t ncoords, const int32_t* positions, const int8_t* keep,
                     double* values, double* scratch)
{
  const int64_t size = (int64_t)ndofs * ndofs;
  double w[MAX_COEFFS];
  for (int64_t c = 0; c < ncells; ++c)
  {
    tabulate_cell(kernel, c, ncoeffs, sources, source_of, gather, constants, coords, ncoords,
                  size, w, scratch);
    const int8_t* k = keep + c * ndofs;
    if (!positions) /* a coordinate list: the element tensors one after the other */
    {
      double* out = values + c * size;
      for (int i = 0; i < ndofs; ++i)
        for (int j = 0; j < ndofs; ++j)
          if (k[i] && k[j])
            out[i * ndofs + j] += scratch[i * ndofs + j];
      continue;
    }
    const int32_t* pos = positions + c * size;
    for (int i = 0; i < ndofs; ++i)
    {
      if (!k[i])
        continue;
      for (int j = 0; j < ndofs; ++j)
        if (k[j])
          values[pos[i * ndofs + j]] += scratch[i * ndofs + j];
    }
  }
}

void assemble_vector(uintptr_t kernel, int64_t ncells, int ndofs, int64_t ncoeffs,
                     const uintptr_t* sources, const int8_t* source_of,
                     const int32_t* gather, const double* constants, const double* coords,
                     int64_t ncoords, const int32_t* dofs, double* values, double* scratch)
{
  double w[MAX_COEFFS];
  for (int64_t c = 0; c < ncells; ++c)
  {
    tabulate_cell(kernel, c, ncoeffs, sources, source_of, gather, constants, coords, ncoords,
                  ndofs, w, scratch);
    const int32_t* d = dofs + c * ndofs;
    for (int i = 0; i < ndofs; ++i)
      values[d[i]] += scratch[i];
  }
}

/* Static condensation of cell-wise dofs l (dea_fenicsx.state._CondensationArrays): from
   the values a of the tangent, S = K_uu - K_ul D^-1 K_lu (D = diag K_ll) with each l's
   m displacements, and the blocks K_ul, K_lu, D^-1 K_lu, D^-1 for the solves; p_* are
   positions in a, spos in s, q_* in the blocks' values. */
void condense_cells(int64_t nuu, const int32_t* uu, int64_t nl, int m, const double* a,
                    const int32_t* ll, const int32_t* p_ul, const int32_t* p_lu,
                    const int32_t* spos, const int32_t* q_ul, const int32_t* q_lu, double* s,
                    double* kul, double* klu, double* b, double* dinv)
{
  for (int64_t q = 0; q < nuu; ++q)
    s[q] = a[uu[q]];
  double bj[64];
  for (int64_t k = 0; k < nl; ++k)
  {
    const double d = 1.0 / a[ll[k]];
    dinv[k] = d;
    const int64_t o = k * m;
    for (int j = 0; j < m; ++j)
    {
      const double v = a[p_lu[o + j]];
      klu[q_lu[o + j]] = v;
      bj[j] = v * d;
      b[q_lu[o + j]] = bj[j];
    }
    for (int i = 0; i < m; ++i)
    {
      const double w = a[p_ul[o + i]];
      kul[q_ul[o + i]] = w;
      const int32_t* sp = spos + (o + i) * m;
      for (int j = 0; j < m; ++j)
        s[sp[j]] -= w * bj[j];
    }
  }
}

/* Elimination of nodes with 2 dofs each (dea_fenicsx.elimination): per node, inv = S_ee^-1,
   its blocks S_ek (2 x m) and S_ke (m x 2) are kept for the solves, and
   S' = S_kk - sum over nodes of S_ke S_ee^-1 S_ek goes into values. */
void eliminate_nodes(int64_t nodes, int m, const double* s, const int32_t* ee,
                     const int32_t* ek, const int32_t* ke, int64_t nkk, const int32_t* kk,
                     const int32_t* kk_in, const int32_t* fill, int64_t nvalues,
                     double* inv, double* s_ek, double* s_ke, double* values)
{
  memset(values, 0, nvalues * sizeof(double));
  for (int64_t i = 0; i < nkk; ++i)
    values[kk_in[i]] = s[kk[i]];
  double w[2 * 64];
  for (int64_t n = 0; n < nodes; ++n)
  {
    const int32_t* p = ee + 4 * n;
    const double a = s[p[0]], b = s[p[1]], c = s[p[2]], d = s[p[3]];
    const double det = a * d - b * c;
    double* iv = inv + 4 * n;
    iv[0] = d / det;
    iv[1] = -b / det;
    iv[2] = -c / det;
    iv[3] = a / det;
    double* ce = s_ek + 2 * m * n;
    double* ck = s_ke + 2 * m * n;
    for (int j = 0; j < 2 * m; ++j)
    {
      ce[j] = s[ek[2 * m * n + j]];
      ck[j] = s[ke[2 * m * n + j]];
    }
    for (int k = 0; k < m; ++k)
    {
      w[k] = iv[0] * ce[k] + iv[1] * ce[m + k];
      w[m + k] = iv[2] * ce[k] + iv[3] * ce[m + k];
    }
    const int32_t* f = fill + (int64_t)m * m * n;
    for (int i = 0; i < m; ++i)
      for (int k = 0; k < m; ++k)
        values[f[i * m + k]] -= ck[2 * i] * w[k] + ck[2 * i + 1] * w[m + k];
  }
}

/* reduced = r_k - S_ke S_ee^-1 r_e */
void reduce_nodes(int64_t nodes, int m, const double* inv, const double* s_ke,
                  const int32_t* eliminated, const int32_t* neighbours, int64_t nkept,
                  const int32_t* kept, const double* r, double* reduced)
{
  for (int64_t i = 0; i < nkept; ++i)
    reduced[i] = r[kept[i]];
  for (int64_t n = 0; n < nodes; ++n)
  {
    const double* iv = inv + 4 * n;
    const double r0 = r[eliminated[2 * n]], r1 = r[eliminated[2 * n + 1]];
    const double t0 = iv[0] * r0 + iv[1] * r1, t1 = iv[2] * r0 + iv[3] * r1;
    const double* ck = s_ke + 2 * m * n;
    const int32_t* nb = neighbours + (int64_t)m * n;
    for (int i = 0; i < m; ++i)
      reduced[nb[i]] -= ck[2 * i] * t0 + ck[2 * i + 1] * t1;
  }
}

/* x_k = x_kept; x_e = S_ee^-1 (r_e - S_ek x_k) */
void expand_nodes(int64_t nodes, int m, const double* inv, const double* s_ek,
                  const int32_t* eliminated, const int32_t* neighbours, int64_t nkept,
                  const int32_t* kept, const double* r, const double* x_kept, double* x)
{
  for (int64_t i = 0; i < nkept; ++i)
    x[kept[i]] = x_kept[i];
  for (int64_t n = 0; n < nodes; ++n)
  {
    const double* ce = s_ek + 2 * m * n;
    const int32_t* nb = neighbours + (int64_t)m * n;
    double q0 = r[eliminated[2 * n]], q1 = r[eliminated[2 * n + 1]];
    for (int k = 0; k < m; ++k)
    {
      q0 -= ce[k] * x_kept[nb[k]];
      q1 -= ce[m + k] * x_kept[nb[k]];
    }
    const double* iv = inv + 4 * n;
    x[eliminated[2 * n]] = iv[0] * q0 + iv[1] * q1;
    x[eliminated[2 * n + 1]] = iv[2] * q0 + iv[3] * q1;
  }
}

/* --- CHOLMOD factorisation of a subdomain with its interface ordered last ------------- */
/* The symmetric matrix M = [A_ii A_ig; A_gi A_gg] (CSR, full storage) is factorised as
   P M P' = L L' with P putting the ninterior rows first, in CHOLMOD's fill-reducing order,
   and the g = n - ninterior interface rows last, in the caller's order. L's trailing g x g
   block L_gg then satisfies L_gg L_gg' = A_gg - A_gi A_ii^-1 A_ig (the Schur complement). */
typedef struct
{
  cholmod_common c;
  cholmod_sparse* A;
  cholmod_factor* L;
  cholmod_dense *X1, *X2, *Y, *E;
  int64_t n, ninterior;
} subdomain_t;

void* subdomain_create(void)
{
  subdomain_t* h = calloc(1, sizeof(subdomain_t));
  if (!h)
    return NULL;
  cholmod_start(&h->c);
  h->c.print = 0;
  h->c.error_handler = NULL;
  h->c.supernodal = CHOLMOD_SUPERNODAL; /* L L', whose trailing block is read below */
  h->c.quick_return_if_not_posdef = 1;
  return h;
}

void subdomain_free(void* handle)
{
  subdomain_t* h = handle;
  if (!h)
    return;
  cholmod_free_sparse(&h->A, &h->c);
  cholmod_free_factor(&h->L, &h->c);
  cholmod_free_dense(&h->X1, &h->c);
  cholmod_free_dense(&h->X2, &h->c);
  cholmod_free_dense(&h->Y, &h->c);
  cholmod_free_dense(&h->E, &h->c);
  cholmod_finish(&h->c);
  free(h);
}

/* order[0:ninterior] are the interior rows, order[ninterior:n] the interface rows. Returns
   0, or 1 if CHOLMOD failed (its status in the handle). */
int subdomain_analyse(void* handle, int64_t n, const int32_t* indptr, const int32_t* indices,
                      int64_t ninterior, const int32_t* order)
{
  subdomain_t* h = handle;
  cholmod_common* c = &h->c;
  const int64_t nnz = indptr[n];
  cholmod_free_sparse(&h->A, c);
  cholmod_free_factor(&h->L, c);
  /* the CSR of a symmetric matrix is its CSC: stype 1 reads the upper triangle */
  h->A = cholmod_allocate_sparse(n, n, nnz, 1, 1, 1, CHOLMOD_REAL, c);
  if (!h->A)
    return 1;
  memcpy(h->A->p, indptr, (n + 1) * sizeof(int32_t));
  memcpy(h->A->i, indices, nnz * sizeof(int32_t));
  h->n = n;
  h->ninterior = ninterior;
  int32_t* perm = malloc((n > 0 ? n : 1) * sizeof(int32_t));
  int32_t* position = malloc((n > 0 ? n : 1) * sizeof(int32_t));
  if (!perm || !position)
  {
    free(perm);
    free(position);
    return 1;
  }
  for (int64_t k = 0; k < n; ++k)
    position[k] = -1;
  for (int64_t k = 0; k < ninterior; ++k)
    position[order[k]] = (int32_t)k;
  int status = 0;
  if (ninterior > 0)
  {
    /* the interior block, renumbered 0..ninterior-1 in the order given, to order it */
    int64_t inz = 0;
    for (int64_t k = 0; k < ninterior; ++k)
    {
      const int32_t r = order[k];
      for (int32_t q = indptr[r]; q < indptr[r + 1]; ++q)
        inz += position[indices[q]] >= 0;
    }
    /* stype 1: ordered as the symmetric matrix it is, not as B B' */
    cholmod_sparse* B = cholmod_allocate_sparse(ninterior, ninterior, inz, 0, 1, 1,
                                                CHOLMOD_PATTERN, c);
    if (!B)
      status = 1;
    else
    {
      int32_t* bp = B->p;
      int32_t* bi = B->i;
      int64_t at = 0;
      for (int64_t k = 0; k < ninterior; ++k)
      {
        bp[k] = (int32_t)at;
        const int32_t r = order[k];
        for (int32_t q = indptr[r]; q < indptr[r + 1]; ++q)
          if (position[indices[q]] >= 0)
            bi[at++] = position[indices[q]];
      }
      bp[ninterior] = (int32_t)at;
      /* the best of CHOLMOD's AMD, METIS and nested-dissection orderings, as on one rank
         (SERIAL_SOLVER's mat_cholmod_nmethods 3) */
      c->nmethods = 3;
      c->postorder = 1;
      cholmod_factor* F = cholmod_analyze(B, c);
      if (!F)
        status = 1;
      else
        for (int64_t k = 0; k < ninterior; ++k)
          perm[k] = order[((int32_t*)F->Perm)[k]];
      cholmod_free_factor(&F, c);
    }
    cholmod_free_sparse(&B, c);
  }
  for (int64_t k = ninterior; k < n; ++k)
    perm[k] = order[k];
  if (status == 0)
  {
    c->nmethods = 1;
    c->method[0].ordering = CHOLMOD_GIVEN;
    c->postorder = 0; /* keeps the interface last */
    h->L = cholmod_analyze_p(h->A, perm, NULL, 0, c);
    status = h->L == NULL || !h->L->is_super;
  }
  free(perm);
  free(position);
  return status;
}

/* Numeric factorisation with the analysed pattern's values; lc (g x g, row-major) receives
   the lower triangle of L_gg, zeros above. Returns 0, 1 if M is not positive definite, 2 on
   another CHOLMOD failure. */
int subdomain_factorise(void* handle, const double* values, double* lc)
{
  subdomain_t* h = handle;
  cholmod_common* c = &h->c;
  memcpy(h->A->x, values, ((int32_t*)h->A->p)[h->n] * sizeof(double));
  if (!cholmod_factorize(h->A, h->L, c) && c->status != CHOLMOD_NOT_POSDEF)
    return 2;
  if (c->status == CHOLMOD_NOT_POSDEF)
    return 1;
  if (c->status < CHOLMOD_OK)
    return 2;
  const int64_t n0 = h->ninterior, g = h->n - h->ninterior;
  memset(lc, 0, g * g * sizeof(double));
  const cholmod_factor* L = h->L;
  const int32_t* super = L->super;
  const int32_t* pi = L->pi;
  const int32_t* px = L->px;
  const int32_t* ls = L->s;
  const double* lx = L->x;
  for (size_t s = 0; s < L->nsuper; ++s)
  {
    const int64_t k1 = super[s], k2 = super[s + 1];
    if (k2 <= n0)
      continue;
    const int64_t nrow = pi[s + 1] - pi[s];
    for (int64_t j = (k1 > n0 ? k1 : n0); j < k2; ++j)
    {
      const int64_t col = j - k1;
      for (int64_t i = col; i < nrow; ++i) /* the rows on and below the diagonal */
        lc[(ls[pi[s] + i] - n0) * g + (j - n0)] = lx[px[s] + i + col * nrow];
    }
  }
  return 0;
}

/* One of CHOLMOD's partial solves, sys, of b (n values) into x */
static int subdomain_solve(subdomain_t* h, int sys, const double* b, cholmod_dense** x)
{
  cholmod_dense in = {0};
  in.nrow = in.nzmax = in.d = h->n;
  in.ncol = 1;
  in.x = (void*)b;
  in.xtype = CHOLMOD_REAL;
  in.dtype = CHOLMOD_DOUBLE;
  return cholmod_solve2(sys, h->L, &in, NULL, x, NULL, &h->Y, &h->E, &h->c);
}

/* out = sys2(sys1(b)), two of CHOLMOD's partial solves. Returns 0, or 1 on failure. */
static int subdomain_two_solves(subdomain_t* h, int sys1, int sys2, const double* b,
                                double* out)
{
  if (!subdomain_solve(h, sys1, b, &h->X1) || !subdomain_solve(h, sys2, h->X1->x, &h->X2))
    return 1;
  memcpy(out, h->X2->x, h->n * sizeof(double));
  return 0;
}

/* y = L^-1 P b. Returns 0, or 1 on failure. */
int subdomain_forward(void* handle, const double* b, double* y)
{
  return subdomain_two_solves(handle, CHOLMOD_P, CHOLMOD_L, b, y);
}

/* x = P' L'^-1 y. Returns 0, or 1 on failure. */
int subdomain_backward(void* handle, const double* y, double* x)
{
  return subdomain_two_solves(handle, CHOLMOD_Lt, CHOLMOD_Pt, y, x);
}
"""

# CHOLMOD (SuiteSparse), the library PETSc's CHOLMOD factorisations use
CHOLMOD_INCLUDE = "/usr/include/suitesparse"

ffi = cffi.FFI()
ffi.cdef(_CDEF)
_lib = None


def _cache_dir() -> Path:
    """``$XDG_CACHE_HOME/dea-fenicsx``, or a folder in the temporary directory where that
    cannot be written (a read-only home)."""
    root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    cache = Path(root) / "dea-fenicsx"
    try:
        cache.mkdir(parents=True, exist_ok=True)
        if os.access(cache, os.W_OK):
            return cache
    except OSError:
        pass
    cache = Path(tempfile.gettempdir()) / f"dea-fenicsx-{os.getuid()}"
    cache.mkdir(exist_ok=True)
    return cache


def library():
    """The compiled functions: built on first use, then loaded from the cache."""
    global _lib
    if _lib is not None:
        return _lib
    digest = hashlib.sha1((_CDEF + _SOURCE + cffi.__version__).encode()).hexdigest()[:16]
    name = f"_dea_clib_{digest}"
    cache = _cache_dir()
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    path = cache / (name + suffix)
    if not path.exists():
        builder = cffi.FFI()
        builder.cdef(_CDEF)
        builder.set_source(
            name,
            _SOURCE,
            extra_compile_args=["-O2", "-g0"],
            include_dirs=[CHOLMOD_INCLUDE],
            libraries=["cholmod"],
        )
        # built in a private folder and moved in place: concurrent first uses (tests in
        # parallel, several ranks) never see a half-written library
        with tempfile.TemporaryDirectory(dir=cache) as tmp:
            built = builder.compile(tmpdir=tmp)
            os.replace(built, path)
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    _lib = module.lib
    return _lib


_DTYPES = {
    "double*": np.float64,
    "int8_t*": np.int8,
    "int32_t*": np.int32,
    "uintptr_t*": np.uintp,
}


def pointer(array: np.ndarray, ctype: str):
    """A C pointer of type ``ctype`` to the data of ``array`` (C-contiguous, of that type)."""
    if not array.flags.c_contiguous or array.dtype != _DTYPES[ctype]:
        raise ValueError(f"a C-contiguous {_DTYPES[ctype].__name__} array is needed for {ctype}")
    return ffi.cast(ctype, array.ctypes.data)
