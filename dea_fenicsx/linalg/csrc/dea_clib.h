/* The C helpers of dea-fenicsx (dea_fenicsx.linalg.clib): the functions Python calls through cffi.
   cffi parses this file as it is (its cdef), so it holds declarations only: no preprocessor
   lines. Each .c file includes it after <stdint.h>, so the compiler checks the definitions
   against it. */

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
void* subdomain_create(void);
void subdomain_free(void* handle);
int subdomain_analyse(void* handle, int64_t n, const int32_t* indptr, const int32_t* indices,
                      int64_t ninterior, const int32_t* order);
int subdomain_factorise(void* handle, const double* values, double* lc);
int subdomain_forward(void* handle, const double* b, double* y);
int subdomain_backward(void* handle, const double* y, double* x);
